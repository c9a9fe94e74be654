"""``qnav sim --ros2``: the simulator as a ROS 2 robot, and a whole trial through the ROS 2 boundary.

:func:`run_ros2_sim` is the simulator's process: the world on a ROS 2 node
(``sim/ros2_robot.py``, on the robot's rmw_zenoh router) and the referee on
qnav's bus (with the lockstep conductor in lockstep).  The ROS 2 bridge
(``qnav bridge``) stands between the two, as it does on a real robot.

:func:`run_ros2_trial` is one trial the whole way: a router for qnav, one
for ROS 2, every service, the bridge and the simulator as processes, in
lockstep (the same trajectory as ``qnav run``) or in real time.
"""
from __future__ import annotations

import json
import os
import time

from services.core.robot import STEP_S
from services.launch import registry
from services.launch.config import merge_params, scenario_params
from services.launch.trial import EXTRA_TICKS, LEAVE_S, TrialError, _record, check_trial_args
from services.runtime.bus import BusOptions
from services.runtime.host import Host
from services.runtime.lockstep import Conductor
from services.runtime.node import Node
from services.runtime.rmw_zenoh import RosNode
from services.runtime.service import service_rng
from sim.scenario import Scenario, load_scenario

DT = STEP_S
DEFAULT_PRESET = "generic_pan_tilt"


def simulated_camera(params: dict) -> dict:
    """The services' parameters for the simulator as a ROS 2 robot: its frames come through the bridge with
    the camera matrix of its CameraInfo, which Vision's ``robust: auto`` takes for a real camera's; they are
    the simulator's renders, so Vision reads them as in process (``robust: off``) unless the parameters say."""
    vision = dict(params.get("vision", {}))
    vision.setdefault("robust", "off")
    return {**params, "vision": vision}


def check_camera_schedule(name: str, preset, camera_rate_hz: float) -> None:
    """Lockstep: the bridge waits for frames on the preset's schedule, so it must be the simulated camera's."""
    if preset.camera.lockstep_rate_hz != camera_rate_hz:
        raise TrialError(f"robot preset {name!r}: camera.lockstep_rate_hz is {preset.camera.lockstep_rate_hz:g} but "
                         f"the simulated camera takes {camera_rate_hz:g} frames a second (base.camera_rate_hz); in "
                         f"lockstep the bridge waits for the frames of the preset's rate")


def run_ros2_sim(scenario: Scenario, start: int, seed: int, bus_opts: BusOptions, *, ros_connect: tuple[str, ...],
                 ros_mode: str = "client", preset: str = DEFAULT_PRESET, clock: str = "realtime",
                 max_time: float = 300.0, params: dict | None = None, participants: list[str] | None = None,
                 record_path: str | None = None) -> dict:
    from services.ros2_bridge.runtime import DEFAULT_ROS_CONNECT, get_preset
    from sim.camera import Camera
    from sim.driver import BaseDriver
    from sim.odometry import Odometry
    from sim.physics import World
    from sim.referee import Referee
    from sim.ros2_robot import SimRos2Robot

    check_trial_args(scenario, start, seed, max_time)
    p = get_preset(preset)
    params = merge_params(scenario_params(scenario), params)
    world = World(scenario, start, seed)
    driver = BaseDriver(world, Camera(world_seed=seed), Odometry(service_rng(seed, "base/odometry")), scenario,
                        params.get("base"))
    if clock == "lockstep":
        check_camera_schedule(preset, p, driver.p.camera_rate_hz)
    ros = RosNode("qnav_sim_robot", domain=p.domain_id, namespace=p.namespace,
                  connect=ros_connect or (DEFAULT_ROS_CONNECT,), mode=ros_mode)
    bus = None
    try:
        robot = SimRos2Robot(driver, p, ros, seed=seed, dt=DT, clock=clock)
        bus = bus_opts.open("qnav sim --ros2")
        conductor = None
        holder: dict[str, Host] = {}

        def on_end() -> None:
            (conductor or holder["host"]).request_stop()

        if clock == "lockstep":
            # a robot without a head: the body-as-head executor takes part (registry.trial_services)
            services = participants or registry.trial_services(params, fixed_head=p.head is None)[0]
            conductor = Conductor(bus, [*services, "base", "referee"], dt=DT,
                                  max_ticks=int(round(max_time / DT)) + EXTRA_TICKS)
        referee = Referee(robot, scenario, start=start, seed=seed, max_time=max_time, on_end=on_end)
        ref_node = Node(referee, bus, seed=seed, clock=clock, dt=DT)
        host = holder["host"] = Host(bus, [ref_node], conductor)
        wall0 = time.monotonic()
        robot.start()
        try:
            host.run()
        finally:
            robot.stop()
        rec = _record(referee, ref_node, f"ros2-{clock}", time.monotonic() - wall0)
        rec["ros2"] = {"preset": p.name, "steps": robot.steps, "frames": robot.frames,
                       "ros_received": dict(ros.received), "ros_rejects": dict(ros.rejects)}
    finally:
        if bus is not None:
            bus.close()
        ros.close()
    if record_path:
        with open(record_path, "w") as f:
            json.dump(rec, f, indent=2)
    return rec


def run_ros2_trial(scenario_path: str, start: int = 0, seed: int = 0, *, clock: str = "lockstep",
                   max_time: float = 120.0, preset: str = DEFAULT_PRESET, log_dir: str | None = None,
                   timeout: float | None = None, params_path: str | None = None) -> dict:
    """One trial through the ROS 2 boundary: simulated robot -> ROS 2 topics -> bridge -> qnav -> cmd_vel
    (``qnav run --ros2``); ``params_path``: a parameters file, as ``qnav run --params``."""
    from services.launch.config import load_params_file
    from services.launch.supervisor import Supervisor, qnav_cmd
    from services.ros2_bridge.runtime import get_preset
    from sim.driver import DriverParams

    scenario = load_scenario(scenario_path)
    check_trial_args(scenario, start, seed, max_time)
    p = get_preset(preset)  # a bad preset is one line before anything starts
    params = simulated_camera(merge_params(scenario_params(scenario), load_params_file(params_path)))
    if clock == "lockstep":
        check_camera_schedule(preset, p, DriverParams(**params.get("base", {})).camera_rate_hz)
    sup = Supervisor(log_dir=log_dir)
    out = os.path.join(log_dir, "trial.json") if log_dir else None
    if out is None:
        import tempfile

        out = os.path.join(tempfile.mkdtemp(prefix="qnav-ros2-"), "trial.json")
    try:
        qnav_ep = sup.start_router(name="router")
        ros_ep = sup.start_router(name="ros2_router")
        extra = ["--dt", str(DT)] if clock == "lockstep" else []
        # a robot without a head (the preset's head: null) gets the body-as-head executor
        services, params = registry.trial_services(params, fixed_head=p.head is None)
        for s in services:
            sup.start(s, qnav_cmd("service", s, "--connect", qnav_ep, "--clock", clock, "--seed", str(seed), *extra,
                                  "--params-json", json.dumps(params.get(s, {}))))
        sup.start("bridge", qnav_cmd("bridge", "--preset", preset, "--connect", qnav_ep, "--ros-connect", ros_ep,
                                     "--clock", clock, "--seed", str(seed)))
        sup.start("sim", qnav_cmd("sim", scenario_path, "--start", str(start), "--seed", str(seed), "--connect",
                                  qnav_ep, "--clock", clock, "--max-time", str(max_time), "--ros2", preset,
                                  "--ros-connect", ros_ep, "--record", out,
                                  *(["--params", params_path] if params_path else [])))
        end = None if timeout is None else time.monotonic() + timeout
        while "sim" not in sup.poll():
            # in lockstep the services leave by themselves (status 0) on the stop tick
            crashed = {n: c for n, c in sup.poll().items() if n != "sim" and (c != 0 or clock != "lockstep")}
            if crashed or (end is not None and time.monotonic() > end):
                raise RuntimeError(f"ROS 2 trial: {'exited: ' + str(crashed) if crashed else 'timed out'}")
            time.sleep(0.1)
        leave = time.monotonic() + LEAVE_S
        while time.monotonic() < leave and len(sup.poll()) < len(services) + 1:
            time.sleep(0.05)
        if not os.path.exists(out):
            raise RuntimeError(f"ROS 2 trial: the simulator exited with status {sup.poll()['sim']} and no record "
                               f"(its log: {log_dir or 'pass log_dir'})")
        with open(out) as f:
            return json.load(f)
    finally:
        sup.stop_all()
