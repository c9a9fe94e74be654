# qnav as containers: a Zenoh router per side, the simulated robot and every
# service in its own container, all from one image (deploy/build-image.sh).
#
#   sudo deploy/build-image.sh                       # once: builds qnav:latest from nothing
#   docker compose up --exit-code-from sim           # runs the scenario to its end, then stops everything
#   docker compose restart target_tracker            # hot-swap one agent while the robot runs
#   docker compose down                              # SIGTERM: every Zenoh session is closed
#
# Profiles split the system as in the paper's Fig. 20: `onboard` (router,
# robot driver or simulator, Pilot, Vision, Visual Memory, Coordinator) and
# `offboard` (its own router, linked to the robot's, and the navigation
# agents).  .env enables both; on a real split run one profile per machine
# and point the off-board router at the robot (QNAV_ROBOT_ROUTER).
x-qnav: &qnav
  image: ${QNAV_IMAGE:-qnav:latest}
  init: true
  stop_grace_period: 10s
  environment:
    OPENBLAS_NUM_THREADS: "1"
    QNAV_LOG: ${QNAV_LOG:-WARNING}

x-onboard: &onboard
  <<: *qnav
  profiles: [onboard]
  depends_on: [router]

x-offboard: &offboard
  <<: *qnav
  profiles: [offboard]
  depends_on: [router-offboard]

services:
  router:
    <<: *qnav
    profiles: [onboard]
    command: [router, --listen, tcp/0.0.0.0:7447]
  sim:
    <<: *onboard
    command: [sim, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}", --start, "${QNAV_START:-0}", --seed, "${QNAV_SEED:-0}",
              --connect, tcp/router:7447, --clock, realtime, --max-time, "${QNAV_MAX_TIME:-300}"]
  coordinator:
    <<: *onboard
    command: [service, coordinator, --connect, tcp/router:7447]
  pilot:
    <<: *onboard
    command: [service, pilot, --connect, tcp/router:7447, --scenario, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}"]
  vision:
    <<: *onboard
    command: [service, vision, --connect, tcp/router:7447, --scenario, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}"]
  visual_memory:
    <<: *onboard
    command: [service, visual_memory, --connect, tcp/router:7447, --scenario, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}"]

  router-offboard:
    <<: *qnav
    profiles: [offboard]
    command: [router, --listen, tcp/0.0.0.0:7447, --connect, "${QNAV_ROBOT_ROUTER:-tcp/router:7447}"]
  communicator:
    <<: *offboard
    command: [service, communicator, --connect, tcp/router-offboard:7447]
  map_manager:
    <<: *offboard
    command: [service, map_manager, --connect, tcp/router-offboard:7447]
  target_tracker:
    <<: *offboard
    command: [service, target_tracker, --connect, tcp/router-offboard:7447, --scenario, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}"]
  risk_manager:
    <<: *offboard
    command: [service, risk_manager, --connect, tcp/router-offboard:7447]
  rescuer:
    <<: *offboard
    command: [service, rescuer, --connect, tcp/router-offboard:7447, --scenario, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}"]
