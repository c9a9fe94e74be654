"""``qnav up``: a router, the simulator and every service as OS processes, in
real time, supervised, until the user stops it.

* The router listens on :data:`DEFAULT_ENDPOINT` (``tcp/127.0.0.1:7447``,
  :data:`services.runtime.bus.DEFAULT_CONNECT`), where every tool (``qnav
  ls``, ``tap``, ``hz``, ``param``, ``swap``, ``teleop``, ``rerun``,
  ``record``) connects by default.
* Every service and the router restart on failure with back-off
  (:class:`~services.launch.supervisor.RestartPolicy`); one that keeps
  crashing is reported ``failed`` and stays down.  Restarts and swaps take a
  warm spare process.
* The stack stays up after the trial, until SIGINT, SIGTERM or SIGHUP, which
  all stop every child (each in its own process group, SIGTERM then SIGKILL
  after a grace period); a child whose supervisor dies gets SIGTERM from the
  kernel.  ``once`` ends with the trial (scripts).
* ``qnav swap`` requests are served while it runs; on a terminal a live
  table shows every process (:mod:`services.launch.board`).
"""
from __future__ import annotations

import json
import os
import signal
import socket
import sys
import tempfile
import time
from typing import Callable

from services.launch import registry
from services.launch.config import load_params_file, merge_params, scenario_params
from services.launch.router import UNAUTHENTICATED
from services.launch.supervisor import RestartPolicy, Supervisor, memory, qnav_cmd
from services.runtime.bus import DEFAULT_CONNECT, BusOptions
from services.runtime.errors import QnavError
from sim.scenario import load_scenario

DEFAULT_ENDPOINT = DEFAULT_CONNECT
DEFAULT_PORT = int(DEFAULT_CONNECT.rsplit(":", 1)[1])


class Stopped(BaseException):
    """SIGTERM or SIGHUP arrived (SIGINT is KeyboardInterrupt)."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _raise_stopped(signum, frame) -> None:
    raise Stopped(signum)


def _check_free(port: int) -> None:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=0.3):
            pass
    except OSError:
        return
    raise QnavError(f"qnav up: tcp/127.0.0.1:{port} is already in use (another qnav up or qnav router?): stop it, "
                    f"or pass --port")


def _say(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def outcome_line(rec: dict) -> str:
    outcome = "reached the target" if rec["reached"] else f"failed ({rec['failure']})"
    return f"{rec['scenario']} start {rec['start']}: {outcome} in {rec['sim_time_s']:.1f} s"


def up(scenario_path: str, *, start: int = 0, seed: int = 0, port: int | None = None, max_time: float = 300.0,
       params_path: str | None = None, out: str | None = None, once: bool = False,
       restart: str = "on-failure", board: bool | None = None, ros2: str | None = None,
       say: Callable[[str], None] = _say) -> tuple[int, dict | None]:
    """Run the stack.  ``ros2``: a robot preset; the simulator is then a ROS 2
    robot on a ROS 2 router of its own (``port`` + 1) and the ROS 2 bridge is
    qnav's base (issue 16).  The exit status: with ``once`` the simulator's (0: the
    target was reached), 1 when a service failed for good before; else 130,
    143 or 129 for the signal that stopped it.  The trial record is returned
    (and kept in ``out``/trial.json) when ``out`` was given.  ``board``: show
    the live table (default: when stderr is a terminal)."""
    from services.launch.board import Board
    from services.launch.swap import SwapHandler

    scenario = load_scenario(scenario_path)
    port = port or DEFAULT_PORT
    _check_free(port)
    if ros2:
        from services.ros2_bridge.runtime import get_preset

        get_preset(ros2)  # a bad preset is one line before anything starts
        if port >= 65535:
            raise QnavError(f"qnav up --ros2: its ROS 2 router listens on the port after qnav's ({port}): pass a "
                            f"lower --port")
        _check_free(port + 1)
    policy = RestartPolicy(mode=restart)
    ep = f"tcp/127.0.0.1:{port}"
    params = merge_params(scenario_params(scenario), load_params_file(params_path))
    log_dir = os.path.join(out, "logs") if out else None
    if out:
        os.makedirs(out, exist_ok=True)
    scratch = None if out else tempfile.TemporaryDirectory(prefix="qnav-up-")  # the record, to say the outcome
    record = os.path.join(out or scratch.name, "trial.json")
    # INFO in the services' logs (what they decide, once per event) unless $QNAV_LOG says otherwise
    sup = Supervisor(log_dir=log_dir, env={"QNAV_LOG": os.environ.get("QNAV_LOG") or "INFO"}, spare=True)
    board = sys.stderr.isatty() if board is None else board
    old = {s: signal.signal(s, _raise_stopped) for s in (signal.SIGTERM, signal.SIGHUP)}
    rc, rec, bus, live = 1, None, None, None
    peaks: dict[str, dict] = {}
    try:
        sup.start_router(port, restart=policy)
        if ros2:  # the simulated robot's ROS 2 graph, and the bridge between it and qnav
            ros_ep = sup.start_router(port + 1, name="ros2_router", restart=policy)
            sup.start("bridge", qnav_cmd("bridge", "--preset", ros2, "--connect", ep, "--ros-connect", ros_ep,
                                         "--seed", str(seed)), restart=policy)
        for s in registry.DEFAULT_SERVICES:
            sup.start(s, qnav_cmd("service", s, "--connect", ep, "--clock", "realtime", "--seed", str(seed),
                                  "--params-json", json.dumps(params.get(s, {}))), restart=policy)
        sim_cmd = qnav_cmd("sim", scenario_path, "--start", str(start), "--seed", str(seed), "--connect", ep,
                           "--clock", "realtime", "--max-time", str(max_time))
        if params_path:
            sim_cmd += ["--params", params_path]
        sim_cmd += ["--record", record]
        if ros2:
            sim_cmd += ["--ros2", ros2, "--ros-connect", ros_ep]
        sup.start("sim", sim_cmd)  # the trial: not restarted
        bus = BusOptions(connect=(ep,)).open("qnav up")
        swapper = SwapHandler(bus, sup)
        tbl = Board(bus, sup)
        say(f"qnav up: router on {ep}; {len(registry.DEFAULT_SERVICES)} services and the simulator started"
            f"{f' as a ROS 2 robot (ROS 2 router on {ros_ep}) with the ROS 2 bridge' if ros2 else ''}"
            f"{' (logs in ' + log_dir + ')' if log_dir else ''}; restart {restart}; `qnav ls`, `qnav swap NAME`, "
            f"`qnav tap` connect here by default; {'the run ends with the trial' if once else 'Ctrl-C stops everything'}")
        say(UNAUTHENTICATED.format(what="qnav up", where=ep))
        if board:
            live = tbl.live()
            live.start()
            say = live.console.print  # lines above the table
        trial_done = False
        failed: set[str] = set()
        next_mem = 0.0
        while True:
            swapper.poll()
            for ev in sup.tend():
                if ev.name == "sim":
                    continue
                if ev.what == "failed":
                    failed.add(ev.name)
                say(f"qnav up: {ev}")
            now = time.monotonic()
            if now >= next_mem:
                next_mem = now + 1.0
                _sample_memory(sup, peaks)
            sim = sup.children.get("sim")
            if not trial_done and sim is not None and sim.state == "exited":
                trial_done = True
                rec = _read(record)
                say(f"qnav up: {outcome_line(rec)}" if rec else f"qnav up: the simulator exited (status {sim.last_rc})")
                if once:
                    rc = 1 if failed else sim.last_rc
                    break
                say("qnav up: the stack stays up (tools can still connect); Ctrl-C stops it")
            time.sleep(0.1)
    except KeyboardInterrupt:
        rc = 130
    except Stopped as e:
        rc = 128 + e.signum
    finally:
        for s in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):  # no second signal in the middle of stopping
            signal.signal(s, signal.SIG_IGN)
        try:
            if live is not None:
                live.stop()
            if bus is not None:
                bus.close()
            sup.stop_all()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
            signal.signal(signal.SIGINT, signal.default_int_handler)
    if rec is None:
        rec = _read(record)
    if out:
        with open(os.path.join(out, "processes.json"), "w") as f:
            json.dump(peaks, f, indent=2)
    else:
        scratch.cleanup()
    return rc, rec


def _read(path: str | None) -> dict | None:
    if path and os.path.exists(path):
        try:
            with open(path) as f:
                return json.load(f)
        except (OSError, ValueError):
            return None
    return None


def _sample_memory(sup: Supervisor, peaks: dict[str, dict]) -> None:
    """Each child's highest private (USS) and shared memory so far, MB."""
    for name, c in sup.children.items():
        if c.proc is None or c.proc.poll() is not None:
            continue
        m = memory(c.proc.pid)
        if m is None:
            continue
        p = peaks.setdefault(name, {})
        for k, v in m.items():
            p[f"{k}_max"] = round(max(p.get(f"{k}_max", 0.0), v), 1)
        p.update(pid=c.proc.pid, restarts=c.restarts)
