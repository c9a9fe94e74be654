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
  kernel.  ``once`` ends with the trial (scripts).  On stdin (a terminal in
  the foreground, or a pipe) ``n`` starts a new trial on the running stack
  (fresh simulator and services, the router stays) and ``q`` stops it.
* ``qnav swap`` requests are served while it runs; on a terminal a live
  table shows every process (:mod:`services.launch.board`).
"""
from __future__ import annotations

import json
import os
import queue
import signal
import socket
import stat
import sys
import tempfile
import threading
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
    target was reached), 1 when a service failed for good before; 0 after
    ``q`` on stdin; else 130, 143 or 129 for the signal that stopped it.  The trial record is returned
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
    if ros2:
        from services.launch.ros2sim import simulated_camera

        params = simulated_camera(params)  # Vision reads the simulated robot's frames as the simulator's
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
        # the body-as-head executor when the parameters name it or the ROS 2 robot has no head
        services, params = registry.trial_services(params, fixed_head=bool(ros2) and get_preset(ros2).head is None)
        for s in services:
            sup.start(s, qnav_cmd("service", s, "--connect", ep, "--clock", "realtime", "--seed", str(seed),
                                  "--params-json", json.dumps(params.get(s, {}))), restart=policy)
        sim_cmd = qnav_cmd("sim", scenario_path, "--start", str(start), "--seed", str(seed), "--connect", ep,
                           "--clock", "realtime", "--max-time", str(max_time))
        if params_path:
            sim_cmd += ["--params", params_path]
        if ros2:
            sim_cmd += ["--ros2", ros2, "--ros-connect", ros_ep]
        sup.start("sim", sim_cmd + ["--record", record])  # the trial: not restarted
        bus = BusOptions(connect=(ep,)).open("qnav up")
        swapper = SwapHandler(bus, sup)
        tbl = Board(bus, sup)
        say(f"qnav up: router on {ep}; {len(services)} services and the simulator started"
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
        trial = 1
        commands = _commands()
        if commands is not None:
            say("qnav up: commands on stdin: n (a new trial on the running stack), q (stop)")
        while True:
            cmd = _next_command(commands)
            if cmd in ("q", "quit"):
                rc = 0
                break
            if cmd in ("n", "new"):
                trial += 1
                # the trial's state lives in the simulator and the services: fresh processes for both, the
                # router (and every tool connected to it) stays
                again = [n for n in sup.children if n not in ("router", "ros2_router") and "~" not in n]
                say(f"qnav up: trial {trial}: restarting the simulator and {len(again) - 1} services")
                cmds = {n: (sup.children[n].cmd, sup.children[n].restart) for n in again if n != "sim"}
                sup.stop_all(names=again)
                for n, (c, pol) in cmds.items():
                    sup.start(n, c, restart=pol)
                record = os.path.join(out or scratch.name, f"trial-{trial}.json")
                sup.start("sim", sim_cmd + ["--record", record])
                trial_done, rec = False, None
                failed.clear()
            elif cmd:
                say(f"qnav up: unknown command {cmd!r}: n (a new trial), q (stop)")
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
                say("qnav up: the stack stays up (tools can still connect); Ctrl-C stops it"
                    + ("; n Enter: a new trial" if commands is not None else ""))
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


def _commands() -> "queue.Queue[str] | None":
    """Lines of stdin, when it can be read without stopping this process: a pipe, or the
    terminal this process is in the foreground of (a background job reading it would be stopped)."""
    try:
        st = os.fstat(0)
        if os.isatty(0):
            if os.tcgetpgrp(0) != os.getpgrp():
                return None
        elif not stat.S_ISFIFO(st.st_mode):
            return None  # /dev/null (systemd, a supervisor), a file
    except OSError:
        return None
    q: queue.Queue[str] = queue.Queue(maxsize=16)

    def read() -> None:
        for line in sys.stdin:
            try:
                q.put_nowait(line.strip().lower()[:32])
            except queue.Full:
                pass

    threading.Thread(target=read, name="qnav-up-stdin", daemon=True).start()
    return q


def _next_command(q) -> str | None:
    if q is None:
        return None
    try:
        return q.get_nowait()
    except queue.Empty:
        return None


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
