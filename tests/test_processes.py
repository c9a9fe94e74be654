"""Processes: qnav up stops everything on Ctrl-C, services report status."""
from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from schemas import keys
from schemas.messages import ServiceStatus
from services.runtime.bus import ZenohBus
from services.launch.supervisor import Supervisor, qnav_cmd
from services.launch.supervisor import free_port, wait_port

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLASS1 = os.path.join(ROOT, "sim", "scenarios", "class1_single.yaml")


def _descendants(pid: int) -> set[int]:
    out = subprocess.run(["ps", "-e", "-o", "pid=,ppid="], capture_output=True, text=True).stdout
    children: dict[int, list[int]] = {}
    for line in out.split("\n"):
        if line.strip():
            p, pp = map(int, line.split())
            children.setdefault(pp, []).append(p)
    seen, todo = set(), [pid]
    while todo:
        for c in children.get(todo.pop(), []):
            if c not in seen:
                seen.add(c)
                todo.append(c)
    return seen


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/status") as f:
            return "zombie" not in f.read().lower()
    except OSError:
        return False


@pytest.mark.timeout(90)
def test_qnav_up_stops_every_process_on_ctrl_c():
    proc = subprocess.Popen(qnav_cmd("up", CLASS1), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            start_new_session=True)
    try:
        end = time.monotonic() + 30
        kids: set[int] = set()
        while time.monotonic() < end:
            kids = _descendants(proc.pid)
            if len(kids) >= 8:  # router, simulator and six services
                break
            time.sleep(0.2)
        assert len(kids) >= 8, kids
        time.sleep(2.0)
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=30)
        time.sleep(0.5)
        alive = [k for k in kids if _running(k)]
        assert alive == [], f"left behind: {alive}"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.timeout(60)
def test_a_service_declares_liveliness_and_publishes_status():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor()
    bus = None
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        sup.start("coordinator", qnav_cmd("service", "coordinator", "--connect", ep))
        bus = ZenohBus(connect=[ep])
        alive, status = set(), []
        bus.watch_alive("qnav/**", lambda k, up: alive.add(k) if up else alive.discard(k))
        bus.subscribe("qnav/r1/coordinator/status", lambda k, p, a: status.append(ServiceStatus.model_validate_json(p)))
        # a malformed bid is dropped and counted, the service keeps running
        end = time.monotonic() + 20
        while time.monotonic() < end and keys.alive_key("r1", "coordinator") not in alive:
            time.sleep(0.05)
        assert keys.alive_key("r1", "coordinator") in alive
        bus.publish("qnav/r1/pilot/bid", b'{"stamp": 0, "sender": "pilot", "bidder": "pilot"}')
        end = time.monotonic() + 10
        while time.monotonic() < end and not (status and status[-1].rejects >= 1):
            time.sleep(0.05)
        assert status and status[-1].rejects == 1 and status[-1].state == "running"
        assert status[-1].rejects_by_reason == {"missing": 1}
        sup.stop("coordinator", sig=signal.SIGKILL)
        end = time.monotonic() + 5
        while time.monotonic() < end and keys.alive_key("r1", "coordinator") in alive:
            time.sleep(0.01)
        assert keys.alive_key("r1", "coordinator") not in alive
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()


@pytest.mark.timeout(60)
def test_a_frozen_service_is_noticed_within_its_lease():
    """SIGSTOP: the process is alive but silent; its liveliness token must
    drop when its 1 s Zenoh lease runs out (zenoh's default would be 10 s)."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor()
    bus = None
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        child = sup.start("coordinator", qnav_cmd("service", "coordinator", "--connect", ep))
        bus = ZenohBus(connect=[ep])
        alive: dict[str, float] = {}
        gone: dict[str, float] = {}
        bus.watch_alive("qnav/**", lambda k, up: (alive if up else gone).__setitem__(k, time.monotonic()))
        key = keys.alive_key("r1", "coordinator")
        end = time.monotonic() + 20
        while time.monotonic() < end and key not in alive:
            time.sleep(0.05)
        assert key in alive
        os.kill(child.proc.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        while time.monotonic() < t0 + 8 and key not in gone:
            time.sleep(0.02)
        assert key in gone, "a frozen service kept its liveliness token"
        assert gone[key] - t0 < 3.0, gone[key] - t0
        os.kill(child.proc.pid, signal.SIGCONT)
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()


@pytest.mark.timeout(150)
def test_qnav_swap_replaces_a_service_of_a_running_qnav_up(tmp_path):
    port = free_port()
    out = tmp_path / "run"
    proc = subprocess.Popen(qnav_cmd("up", CLASS1, "--port", str(port), "--out", str(out)), cwd=ROOT,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        time.sleep(8.0)  # the scan is over, the robot is under way
        sw = subprocess.run(qnav_cmd("swap", "target_tracker", "--connect", f"tcp/127.0.0.1:{port}"),
                            capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert sw.returncode == 0, sw.stderr
        old_pid, new_pid = [int(w) for w in sw.stdout.split() if w.isdigit()]
        assert old_pid != new_pid
        assert not _running(old_pid), "the old process was not stopped"
        assert _running(new_pid)
        bad = subprocess.run(qnav_cmd("swap", "nobody", "--connect", f"tcp/127.0.0.1:{port}"),
                             capture_output=True, text=True, timeout=60, cwd=ROOT)
        assert bad.returncode == 1 and "nobody" in bad.stderr
        stdout, _ = proc.communicate(timeout=120)
        assert proc.returncode == 0 and "reached the target" in stdout
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
