# qnav as containers: a Zenoh router per side, the simulated robot and every
# service in its own container, all from one image (deploy/build-image.sh).
# The commands for docker-compose 1.29 (Debian 12's; `docker compose` v2 takes
# the same ones):
#
#   sudo deploy/build-image.sh                       # once: qnav:latest from nothing (cached stages)
#   docker-compose up                                # the scenario runs; the sim prints its record and exits
#                                                    #   0 (reached) or 1; Ctrl-C stops the rest
#   docker-compose restart target_tracker            # meanwhile, in another terminal: replace one agent
#   docker-compose down -v                           # SIGTERM: every Zenoh session is closed
#
# In a script: `docker-compose up -d` and `docker wait $(docker-compose ps -q sim)`
# (prints the sim's exit status).  Not `up --exit-code-from sim`: it implies
# --abort-on-container-exit, so a restarted container ends the whole run.
#
# Every service restarts on failure (a crash, a non-zero exit; docker's
# back-off doubles from 100 ms), at most 5 times; the sim's exit is the
# trial's end and is never restarted.
#
# Profiles split the system as in the paper's Fig. 20: `onboard` (router,
# robot driver or simulator, Pilot, Vision, Visual Memory, Coordinator) and
# `offboard` (its own router, linked to the robot's, and the navigation
# agents).  .env enables both; on a real split run one profile per machine
# and point the off-board router at the robot (QNAV_ROBOT_ROUTER).
#
# Secured as deploy/README.md describes: every link is mutual TLS, and both
# routers run the shipped access control (deploy/robot/router.json5,
# deploy/offboard/router.json5): a container publishes only on keys of its
# own certificate's name, and only the operator role may teleoperate, set
# parameters or swap.  Each router container first makes its side's
# certificates (deploy/make-certs.sh, one at a time under a lock) into the
# `tls` volume, which every other container mounts read-only, and keeps
# what the volume already holds; the others start once their router
# listens.  On two machines, copy each side's certificates of one CA into
# its volume first (deploy/README.md, "Containers on two machines").
#
# The `lab` profile is a Dask cluster for `qnav experiment/tune --cluster`
# (deploy/README.md, "A cluster for experiments"): a scheduler, published on
# the host's 127.0.0.1:8786 (QNAV_SCHEDULER_BIND, QNAV_SCHEDULER_PORT; it runs
# whatever a client sends: publish it only to a network you trust), and
# workers of one trial at a time each, from an image with the lab extra
# (QNAV_EXTRAS=lab deploy/build-image.sh qnav:lab; QNAV_LAB_IMAGE):
#
#   docker-compose --profile lab up -d --scale worker=4
#   qnav experiment SCENARIO... --cluster tcp://localhost:8786
x-qnav: &qnav
  image: ${QNAV_IMAGE:-qnav:latest}
  init: true
  restart: on-failure:5
  stop_grace_period: 10s
  environment: &env
    OPENBLAS_NUM_THREADS: "1"
    QNAV_LOG: ${QNAV_LOG:-INFO}
    QNAV_TLS_DIR: /tls
  volumes:
    - tls:/tls:ro

x-onboard: &onboard
  <<: *qnav
  profiles: [onboard]
  depends_on:
    router:
      condition: service_healthy

x-offboard: &offboard
  <<: *qnav
  profiles: [offboard]
  depends_on:
    router-offboard:
      condition: service_healthy

# a router container: its side's certificates first ($CERTS), then `qnav router`; healthy once it listens
x-router: &router
  <<: *qnav
  entrypoint: [bash, -c, 'flock /tls/.lock bash /opt/qnav/deploy/make-certs.sh /tls --san DNS:router
                          --san DNS:router-offboard $$CERTS >&2 && exec qnav "$$@"', router]
  volumes:
    - tls:/tls
  healthcheck:
    test: [CMD, grep, -q, ":1D17 00000000:0000 0A", /proc/net/tcp]
    interval: 1s
    timeout: 2s
    retries: 120

services:
  router:
    <<: *router
    profiles: [onboard]
    environment:
      <<: *env
      CERTS: robot-router base coordinator pilot vision visual_memory supervisor teleop operator
    command: [router, --zenoh-config, /opt/qnav/deploy/robot/router.json5, --tls-name, robot-router]
  sim:
    <<: *onboard
    restart: "no"  # its exit is the trial's end
    command: [sim, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}", --start, "${QNAV_START:-0}", --seed, "${QNAV_SEED:-0}",
              --connect, tls/router:7447, --clock, realtime, --max-time, "${QNAV_MAX_TIME:-300}"]
  coordinator:
    <<: *onboard
    command: [service, coordinator, --connect, tls/router:7447]
  pilot:
    <<: *onboard
    command: [service, pilot, --connect, tls/router:7447, --scenario, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}"]
  vision:
    <<: *onboard
    command: [service, vision, --connect, tls/router:7447, --scenario, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}"]
  visual_memory:
    <<: *onboard
    command: [service, visual_memory, --connect, tls/router:7447, --scenario, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}"]

  router-offboard:
    <<: *router
    profiles: [offboard]
    environment:
      <<: *env
      CERTS: offboard-router communicator map_manager target_tracker risk_manager rescuer teleop operator
    command: [router, --zenoh-config, /opt/qnav/deploy/offboard/router.json5, --tls-name, offboard-router,
              --connect, "${QNAV_ROBOT_ROUTER:-tls/router:7447}"]
  communicator:
    <<: *offboard
    command: [service, communicator, --connect, tls/router-offboard:7447]
  map_manager:
    <<: *offboard
    command: [service, map_manager, --connect, tls/router-offboard:7447]
  target_tracker:
    <<: *offboard
    command: [service, target_tracker, --connect, tls/router-offboard:7447, --scenario, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}"]
  risk_manager:
    <<: *offboard
    command: [service, risk_manager, --connect, tls/router-offboard:7447]
  rescuer:
    <<: *offboard
    command: [service, rescuer, --connect, tls/router-offboard:7447, --scenario, "${QNAV_SCENARIO:-scenarios/class1_single.yaml}"]

  scheduler:
    <<: *qnav
    image: ${QNAV_LAB_IMAGE:-qnav:lab}
    profiles: [lab]
    volumes: []
    command: [cluster, scheduler, --port, "8786"]
    ports: ["${QNAV_SCHEDULER_BIND:-127.0.0.1}:${QNAV_SCHEDULER_PORT:-8786}:8786"]  # 0.0.0.0: workers elsewhere
    healthcheck:  # listening on 8786 (0x2252)
      test: [CMD, grep, -q, ":2252 00000000:0000 0A", /proc/net/tcp]
      interval: 1s
      timeout: 2s
      retries: 120
  worker:
    <<: *qnav
    image: ${QNAV_LAB_IMAGE:-qnav:lab}
    profiles: [lab]
    volumes: []
    command: [cluster, worker, "tcp://scheduler:8786", --nworkers, "${QNAV_WORKER_PROCS:-1}"]
    depends_on:
      scheduler:
        condition: service_healthy

volumes:
  tls:
