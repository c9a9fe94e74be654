"""Real time, every service its own process, as deployed: services killed,
restarted and swapped mid-run while the robot drives, and the run still
reaches the target.  Long (half a minute each) and timing-sensitive: the
robot has to stop within its bids' time-to-live and the base's watchdog."""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import threading
import time

import pytest

from schemas import keys
from schemas.messages import Decision, Odometry
from services.launch import registry
from services.launch.supervisor import Supervisor, free_port, qnav_cmd, wait_port
from services.runtime.bus import ZenohBus
from sim.scenario import load_scenario
from tests.support.paths import CLASS1, ROOT, SCENARIO_DIR
from tests.support.procs import running
from tests.support.wait import wait_until
from tests.support.zenoh import Alive


def _tt_steers(payload: bytes) -> bool:
    """A Coordinator decision giving the motion to the Target Tracker's bid (the robot under way to its target)."""
    d = Decision.model_validate_json(payload)
    return d.resource == "motion" and d.origin == "target_tracker"


@pytest.mark.timeout(150)
def test_qnav_swap_replaces_a_service_of_a_running_qnav_up(tmp_path):
    port = free_port()
    out = tmp_path / "run"
    proc = subprocess.Popen(qnav_cmd("up", CLASS1, "--port", str(port), "--out", str(out), "--once"), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    bus = None
    try:
        # once the scan is over and the robot under way: the Target Tracker's move bid wins the motion
        wait_port(port, timeout=60)
        bus = ZenohBus(connect=[f"tcp/127.0.0.1:{port}"])
        steering = threading.Event()
        bus.subscribe(keys.key("r1", "coordinator", "decision"),
                      lambda k, p, a: _tt_steers(p) and steering.set())
        assert steering.wait(60), "the Target Tracker never steered the robot"
        sw = subprocess.run(qnav_cmd("swap", "target_tracker", "--connect", f"tcp/127.0.0.1:{port}"),
                            capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert sw.returncode == 0, sw.stderr
        old_pid, new_pid = [int(w) for w in sw.stdout.split() if w.isdigit()]
        assert old_pid != new_pid
        assert running(new_pid)
        # the answer comes once the new process serves; the old one drains after it
        wait_until(lambda: not running(old_pid), 10, "the old process to stop")
        bad = subprocess.run(qnav_cmd("swap", "nobody", "--connect", f"tcp/127.0.0.1:{port}"),
                             capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert bad.returncode == 1 and "nobody" in bad.stderr
        stdout, _ = proc.communicate(timeout=120)
        assert proc.returncode == 0 and "reached the target" in stdout
    finally:
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.timeout(150)
def test_qnav_up_restarts_a_killed_agent_within_2_s_and_the_robot_arrives(tmp_path):
    """kill -9 of the Target Tracker while it steers: qnav up's on-failure policy
    has a new process reporting its status within 2 s, and the trial reaches
    the target."""
    from schemas.messages import ServiceStatus

    port = free_port()
    proc = subprocess.Popen(qnav_cmd("up", CLASS1, "--port", str(port), "--out", str(tmp_path / "run"), "--once"),
                            cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    bus = None
    try:
        wait_port(port, timeout=60)
        bus = ZenohBus(connect=[f"tcp/127.0.0.1:{port}"])
        steering = threading.Event()
        bus.subscribe(keys.key("r1", "coordinator", "decision"), lambda k, p, a: _tt_steers(p) and steering.set())
        pids: dict[int, float] = {}
        bus.subscribe(keys.key("r1", "target_tracker", "status"),
                      lambda k, p, a: pids.setdefault(ServiceStatus.model_validate_json(p).pid, time.monotonic()))
        assert steering.wait(60), "the Target Tracker never steered the robot"
        (old,) = list(pids)
        os.kill(old, signal.SIGKILL)
        t0 = time.monotonic()
        new = wait_until(lambda: [p for p in pids if p != old], 10, "a restarted Target Tracker")[0]
        assert pids[new] - t0 < 2.0, f"back after {pids[new] - t0:.2f} s"
        stdout, stderr = proc.communicate(timeout=120)
        assert proc.returncode == 0 and "reached the target" in stdout, stderr[-2000:]
        assert "qnav up: target_tracker exited (status -9 = SIGKILL); restarting in 0.2 s" in stderr
        procs = json.loads((tmp_path / "run" / "processes.json").read_text())
        assert procs["target_tracker"]["restarts"] == 1 and procs["target_tracker"]["pid"] == new
    finally:
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.timeout(240)
def test_killing_target_tracker_stops_robot_and_restart_resumes(tmp_path):
    """Real time, every service its own process: SIGKILL the Target Tracker
    mid-run; its bids go stale, the base's watchdog stops the robot, nothing
    else crashes; a new Target Tracker resumes the run to the target."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor(log_dir=str(tmp_path / "logs"))
    bus = None
    record = tmp_path / "trial.json"
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        from services.launch.config import scenario_params

        sp = scenario_params(load_scenario(CLASS1))

        def start(name):
            p = json.dumps(sp.get(name, {}))
            sup.start(name, qnav_cmd("service", name, "--connect", ep, "--clock", "realtime", "--params-json", p))

        for s in registry.DEFAULT_SERVICES:
            start(s)
        speeds: list[tuple[float, float]] = []
        lock = threading.Lock()
        bus = ZenohBus(connect=[ep])

        def on_odom(k, p, a):
            m = Odometry.model_validate_json(p)
            v = math.hypot(0.5 * (m.dx.lo[-1] + m.dx.hi[-1]), 0.5 * (m.dy.lo[-1] + m.dy.hi[-1])) / max(m.dt, 1e-3)
            with lock:
                speeds.append((time.monotonic(), v))

        bus.subscribe(keys.key("r1", "base", "odom"), on_odom)
        tt_wins: list[float] = []

        def on_decision(k, p, a):
            d = Decision.model_validate_json(p)
            if d.resource == "motion" and d.origin == "target_tracker":
                with lock:
                    tt_wins.append(d.stamp)

        bus.subscribe(keys.key("r1", "coordinator", "decision"), on_decision)
        Alive(bus).wait_up(*registry.DEFAULT_SERVICES, timeout=60)
        sup.start("sim", qnav_cmd("sim", CLASS1, "--start", "0", "--connect", ep, "--clock", "realtime",
                                  "--max-time", "90", "--record", str(record)))

        def speed_now(window=0.25):
            now = time.monotonic()
            with lock:
                vs = [v for t, v in speeds if t > now - window]
            return max(vs) if vs else None

        end = time.monotonic() + 30
        while time.monotonic() < end and not (speed_now() or 0) > 0.15:
            time.sleep(0.05)
        assert (speed_now() or 0) > 0.15, "the robot never started moving"

        def tt_won():
            with lock:
                return bool(tt_wins)

        wait_until(tt_won, 30, "a motion decision won by the Target Tracker")
        sup.stop("target_tracker", sig=9)
        t_kill = time.monotonic()
        t_kill_wall = time.time()
        stopped_at = None
        while time.monotonic() < t_kill + 4.0:
            v = speed_now(0.15)
            if v is not None and v < 0.01:
                stopped_at = time.monotonic()
                break
            time.sleep(0.02)
        assert stopped_at is not None, "the robot did not stop after the Target Tracker died"
        # its bids went stale within their time-to-live (0.5 s, plus one decision period)
        with lock:
            last_win = max(tt_wins)
        assert last_win - t_kill_wall <= 0.5 + 0.15, last_win - t_kill_wall
        # then the base's watchdog (0.3 s) and its deceleration; generous for a loaded CI machine
        assert stopped_at - t_kill < 3.0, stopped_at - t_kill
        time.sleep(1.0)
        assert (speed_now(0.5) or 0) < 0.01, "the robot moved with no Target Tracker"
        assert sup.poll() == {}, f"a service crashed: {sup.poll()}"
        start("target_tracker")
        sim = sup.children["sim"].proc
        rc = sim.wait(timeout=120)
        assert rc == 0, open(sup.children["sim"].log_path).read()[-2000:]
        rec = json.loads(record.read_text())
        assert rec["reached"] is True
        assert {n for n in sup.poll() if n != "sim"} == set(), f"a service crashed: {sup.poll()}"
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()


@pytest.mark.timeout(300)
def test_killing_each_navigation_agent_in_turn_the_robot_still_reaches_the_target(tmp_path):
    """Real time, class 3: SIGKILL each navigation agent in turn mid-run and
    start a new one; no other service crashes and the robot reaches the target."""
    from services.launch.config import scenario_params

    path = os.path.join(SCENARIO_DIR, "class3_landmarks.yaml")
    sp = scenario_params(load_scenario(path))
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor(log_dir=str(tmp_path / "logs"))
    record = tmp_path / "trial.json"
    bus = None
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        bus = ZenohBus(connect=[ep])
        alive = Alive(bus)
        steering = threading.Event()
        bus.subscribe(keys.key("r1", "coordinator", "decision"), lambda k, p, a: _tt_steers(p) and steering.set())

        def start(name):
            sup.start(name, qnav_cmd("service", name, "--connect", ep, "--clock", "realtime",
                                     "--params-json", json.dumps(sp.get(name, {}))))

        for s in registry.DEFAULT_SERVICES:
            start(s)
        alive.wait_up(*registry.DEFAULT_SERVICES, timeout=60)
        sup.start("sim", qnav_cmd("sim", path, "--start", "2", "--connect", ep, "--clock", "realtime",
                                  "--max-time", "150", "--record", str(record)))
        # past the initial scan, the robot under way: the Target Tracker's move bid wins the motion
        assert steering.wait(60), "the Target Tracker never steered the robot"
        for victim in ("target_tracker", "risk_manager", "rescuer", "map_manager", "communicator"):
            sup.stop(victim, sig=9)
            alive.wait_down(victim)  # its token goes with its Zenoh lease (1 s)
            assert set(sup.poll()) <= {"sim"}, f"a service crashed when {victim} died: {sup.poll()}"
            start(victim)
            alive.wait_up(victim, timeout=60)
        rc = sup.children["sim"].proc.wait(timeout=200)
        rec = json.loads(record.read_text())
        assert rc == 0 and rec["reached"] is True, rec
        assert set(sup.poll()) == {"sim"}, f"a service crashed: {sup.poll()}"
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()


@pytest.mark.timeout(200)
def test_qnav_up_runs_a_new_trial_on_the_running_stack(tmp_path):
    """After the trial the stack stays up; `n` on stdin starts a fresh simulator
    and fresh services on the same router (a tool connected to it sees the
    second trial too), `q` stops everything with status 0."""
    port = free_port()
    out = tmp_path / "run"
    proc = subprocess.Popen(qnav_cmd("up", CLASS1, "--port", str(port), "--out", str(out)), cwd=ROOT,
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    bus = None
    lines: list[str] = []

    def read() -> None:
        for line in proc.stderr:
            lines.append(line)

    threading.Thread(target=read, daemon=True).start()
    try:
        wait_port(port, timeout=60)
        bus = ZenohBus(connect=[f"tcp/127.0.0.1:{port}"])  # connected once, across both trials
        pids: dict[str, set[int]] = {}
        from schemas.messages import ServiceStatus

        def on_status(k, p, a):
            st = ServiceStatus.model_validate_json(p)
            pids.setdefault(st.service, set()).add(st.pid)

        bus.subscribe("qnav/r1/*/status", on_status)
        wait_until(lambda: any("the stack stays up" in ln for ln in lines), 120, "the first trial's end")
        assert any("reached the target" in ln for ln in lines), "".join(lines)[-2000:]
        proc.stdin.write("n\n")
        proc.stdin.flush()
        wait_until(lambda: sum("reached the target" in ln for ln in lines) >= 2, 150, "the second trial's end")
        assert any("trial 2: restarting the simulator and 9 services" in ln for ln in lines)
        rec2 = json.loads((out / "trial-2.json").read_text())
        assert rec2["reached"] is True and json.loads((out / "trial.json").read_text())["reached"] is True
        assert all(len(pids.get(s, ())) >= 2 for s in registry.DEFAULT_SERVICES), pids  # fresh processes
        proc.stdin.write("q\n")
        proc.stdin.flush()
        assert proc.wait(timeout=30) == 0
    finally:
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
