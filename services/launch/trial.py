"""One simulated trial, in one process or as separate processes over Zenoh.

``run_trial`` is what ``qnav run`` does.  In-process, every service, the
simulated base, the referee and the lockstep conductor share one local bus
and one thread.  Over Zenoh, a router and every service run as their own OS
processes; this process is the simulator (base, referee and conductor).
Both run the very same service code on the same lockstep clock, so the same
scenario and seed give the same trajectory, byte for byte.
"""
from __future__ import annotations

import json
import logging
import math
import time
from typing import Any, Callable

from services.core.robot import STEP_S
from services.launch import registry
from services.launch.config import merge_params, scenario_params
from services.runtime.bus import BusOptions, LocalBus, ZenohBus
from services.runtime.errors import QnavError
from services.runtime.host import Host
from services.runtime.lockstep import Conductor
from services.runtime.node import Node
from services.runtime.service import service_rng
from sim.scenario import Scenario, load_scenario

log = logging.getLogger("qnav.trial")

DT = STEP_S
# a lockstep run ends on its own stop tick: these bound what happens when it does not
EXTRA_TICKS = 10  # ticks the conductor may run past max_time (the stop tick, then the services' leaving)
LEAVE_S = 10.0  # wall seconds a distributed run waits for its service processes to leave by themselves
MODES = ("inproc", "zenoh")


class TrialError(QnavError, ValueError):
    """A trial that cannot start as asked (a start that does not exist, a bad time limit, seed or mode)."""


CAMERAS = ("render", "model")


def camera_params(camera: str) -> dict:
    """The parameters that choose the simulated camera: ``render`` or ``model`` (the fast sensor mode)."""
    if camera not in CAMERAS:
        raise TrialError(f"camera must be 'render' or 'model', not {camera!r}")
    return {"base": {"camera": camera}}


def check_trial_args(scenario: Scenario, start: int, seed: int, max_time: float, mode: str | None = None) -> None:
    """Refuse, naming it, an argument no trial can run with (:class:`TrialError`)."""
    n = len(scenario.starts)
    if isinstance(start, bool) or not isinstance(start, int) or not 0 <= start < n:
        raise TrialError(f"start {start!r}: {scenario.path} has start{'s 0 to ' + str(n - 1) if n > 1 else ' 0'}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise TrialError(f"seed {seed!r}: a seed is a whole number, 0 or more")
    if isinstance(max_time, bool) or not isinstance(max_time, (int, float)) or not math.isfinite(max_time) \
            or max_time <= 0:
        raise TrialError(f"max time {max_time!r}: simulated seconds, a finite number above 0")
    if mode is not None and mode not in MODES:
        raise TrialError(f"mode must be 'inproc' or 'zenoh', not {mode!r}")


def _record(referee, ref_node: Node, mode: str, wall_s: float, ok: bool = True) -> dict:
    """The trial record; one that ended without the referee's end (aborted) says the simulated time it reached."""
    rec = referee.record(mode, wall_s)
    if not referee.ended:
        rec["sim_time_s"] = round(max(0.0, ref_node.ctx.now - referee.t0), 3)
    if not ok and rec["failure"] in (None, "aborted"):
        rec["failure"] = "aborted"
        rec["reached"] = False
    return rec


def build_sim(scenario: Scenario, start: int, seed: int, max_time: float, bus, on_end, clock: str = "lockstep",
              dt: float = DT, driver_params: dict | None = None):
    from sim.camera import Camera
    from sim.driver import BaseDriver
    from sim.odometry import Odometry
    from sim.physics import World
    from sim.referee import Referee

    world = World(scenario, start, seed)
    camera = Camera(world_seed=seed)
    odometry = Odometry(service_rng(seed, "base/odometry"))
    driver = BaseDriver(world, camera, odometry, scenario, driver_params)
    referee = Referee(driver, scenario, start=start, seed=seed, max_time=max_time, on_end=on_end)
    nodes = [Node(driver, bus, seed=seed, clock=clock, dt=dt), Node(referee, bus, seed=seed, clock=clock, dt=dt)]
    return referee, nodes


def run_trial(scenario: Scenario | str, start: int = 0, seed: int = 0, mode: str = "inproc",
              max_time: float = 120.0, params: dict | None = None, services: tuple[str, ...] | None = None,
              log_dir: str | None = None, timeout: float | None = None,
              taps: list[tuple[str, "Callable[[str, bytes, bytes | None], None]"]] | None = None,
              on_build: "Callable[[Any], None] | None" = None, camera: str | None = None) -> dict:
    """Run one trial; ``taps`` (in-process only) are extra bus subscribers
    ``(keyexpr, callback(key, payload, attachment))`` that see every message;
    ``on_build(referee)`` (in-process only) gets the referee, and through it
    the simulator's truth, for experiments that compare beliefs with it.
    ``camera``: ``render`` (frames for Vision) or ``model`` (the fast
    sensor mode, ``sim/sensor_model.py``); None: as ``params`` say
    (``base.camera``, default render)."""
    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    check_trial_args(scenario, start, seed, max_time, mode)
    params = merge_params(scenario_params(scenario), params)
    if camera is not None:
        params = merge_params(params, camera_params(camera))
    if services:
        services = tuple(services)
    else:  # the default services, and an optional one the parameters name (the body-as-head executor)
        services, params = registry.trial_services(params)
    max_ticks = int(round(max_time / DT)) + EXTRA_TICKS
    wall0 = time.monotonic()
    if mode == "inproc":
        bus = LocalBus()
        for expr, cb in taps or ():
            bus.subscribe(expr, cb)
        conductor = Conductor(bus, [*services, "base", "referee"], dt=DT, max_ticks=max_ticks)
        referee, sim_nodes = build_sim(scenario, start, seed, max_time, bus, conductor.request_stop,
                                       driver_params=params.get("base"))
        if on_build is not None:
            on_build(referee)
        nodes = [Node(registry.load(s)(params.get(s)), bus, seed=seed, clock="lockstep", dt=DT) for s in services]
        ok = Host(bus, sim_nodes + nodes, conductor, local=True).run(timeout=timeout)
    else:
        ok, referee, sim_nodes = _run_zenoh(scenario, start, seed, max_time, params, services, max_ticks, log_dir,
                                            timeout)
    return _record(referee, sim_nodes[1], mode, time.monotonic() - wall0, ok)


def _run_zenoh(scenario, start, seed, max_time, params, services, max_ticks, log_dir, timeout):
    from services.launch.supervisor import Supervisor, qnav_cmd

    sup = Supervisor(log_dir=log_dir)
    try:
        endpoint = sup.start_router()
        for s in services:
            sup.start(s, qnav_cmd("service", s, "--connect", endpoint, "--clock", "lockstep", "--seed", str(seed),
                                  "--dt", str(DT), "--params-json", json.dumps(params.get(s, {}))))
        bus = ZenohBus(connect=[endpoint])
        conductor = Conductor(bus, [*services, "base", "referee"], dt=DT, max_ticks=max_ticks)
        referee, sim_nodes = build_sim(scenario, start, seed, max_time, bus, conductor.request_stop,
                                       driver_params=params.get("base"))
        host = Host(bus, sim_nodes, conductor)
        ok = host.run(timeout=timeout)
        # the services leave by themselves on the stop tick
        end = time.monotonic() + LEAVE_S
        while time.monotonic() < end and len(sup.poll()) < len(services):
            time.sleep(0.02)
        return ok, referee, sim_nodes
    finally:
        sup.stop_all()


def run_sim_process(scenario: Scenario, start: int, seed: int, bus_opts: BusOptions, clock: str = "realtime",
                    max_time: float = 300.0, params: dict | None = None, participants: list[str] | None = None,
                    record_path: str | None = None) -> dict:
    """The simulator as its own process (``qnav sim``): the base and the
    referee on a Zenoh bus.  In real time it runs until the trial ends or it
    is stopped; in lockstep it also conducts the clock for ``participants``."""
    check_trial_args(scenario, start, seed, max_time)
    params = merge_params(scenario_params(scenario), params)
    bus = bus_opts.open("qnav sim")
    wall0 = time.monotonic()
    conductor = None
    holder: dict[str, Host] = {}

    def on_end() -> None:
        if conductor is not None:
            conductor.request_stop()
        else:
            holder["host"].request_stop()

    if clock == "lockstep":
        conductor = Conductor(bus, [*(participants or registry.DEFAULT_SERVICES), "base", "referee"], dt=DT,
                              max_ticks=int(round(max_time / DT)) + EXTRA_TICKS)
    referee, nodes = build_sim(scenario, start, seed, max_time, bus, on_end, clock=clock,
                               driver_params=params.get("base"))
    host = holder["host"] = Host(bus, nodes, conductor)
    host.run()
    rec = _record(referee, nodes[1], f"zenoh-{clock}", time.monotonic() - wall0)
    if record_path:
        with open(record_path, "w") as f:
            json.dump(rec, f, indent=2)
    return rec
