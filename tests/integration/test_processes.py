"""Processes: qnav up stops everything on SIGINT, SIGTERM, SIGHUP and its own SIGKILL, services report status and liveliness
(qnav swap in a running qnav up: tests/system/test_realtime_faults.py)."""
from __future__ import annotations

import os
import signal
import subprocess
import time

import pytest

from schemas import keys
from schemas.messages import ServiceStatus
from services.runtime.bus import ZenohBus
from services.launch import registry
from services.launch.supervisor import Supervisor, free_port, qnav_cmd, wait_port
from tests.support.paths import CLASS1, ROOT
from tests.support.procs import descendants, running
from tests.support.zenoh import Alive


@pytest.mark.timeout(260)  # a hang guard above the waits' sum: twelve processes start on a loaded 2-core machine
@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM, signal.SIGHUP, signal.SIGKILL],
                         ids=["SIGINT", "SIGTERM", "SIGHUP", "SIGKILL"])
def test_qnav_up_stops_every_process_on_each_signal(sig):
    """Ctrl-C, systemd's and docker's SIGTERM, a closed terminal's SIGHUP: qnav up
    stops every child it started, the warm spare included, and exits 128 + the
    signal; killed outright (SIGKILL), its children get SIGTERM from the kernel
    (PR_SET_PDEATHSIG) and end by themselves."""
    port = free_port()
    proc = subprocess.Popen(qnav_cmd("up", CLASS1, "--port", str(port)), cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, start_new_session=True)
    bus = None
    try:
        # the signal once every service is up (alive on the bus), not in the middle of starting
        wait_port(port, timeout=60)
        bus = ZenohBus(connect=[f"tcp/127.0.0.1:{port}"])
        Alive(bus).wait_up(*registry.DEFAULT_SERVICES, timeout=60)
        end = time.monotonic() + 30
        while time.monotonic() < end and len(kids := descendants(proc.pid)) < 12:
            time.sleep(0.2)  # router, simulator, 9 services and the warm spare
        assert len(kids) >= 12, kids
        bus.close()
        bus = None
        proc.send_signal(sig)
        rc = proc.wait(timeout=90)  # twelve processes to stop; on a loaded machine the first run took over 30 s
        assert rc == (-9 if sig == signal.SIGKILL else 128 + sig), proc.stderr.read()[-2000:]
        alive: list[int] = []
        end = time.monotonic() + 10  # the last children may take a moment to be reaped
        while time.monotonic() < end and (alive := [k for k in kids if running(k)]):
            time.sleep(0.05)
        assert alive == [], f"left behind: {alive}"
    finally:
        if bus is not None:
            bus.close()
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


@pytest.mark.timeout(60)
def test_an_orphan_whose_shutdown_hangs_still_ends(tmp_path):
    """A supervised child that ignores SIGTERM (a shutdown that never ends)
    and whose supervisor is killed outright ends by itself ORPHAN_GRACE_S
    later: nobody is left to send it SIGKILL."""
    import sys

    from services.launch.supervisor import ORPHAN_GRACE_S
    from tests.support.wait import wait_until

    ready = tmp_path / "ready"
    child = ("import signal, sys, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
             "from services.launch.supervisor import follow_parent; follow_parent(); "
             f"open({str(ready)!r}, 'w').close(); time.sleep(120)")
    parent = ("import os, subprocess, sys, time; "
              "env = {**os.environ, 'QNAV_SUPERVISOR_PID': str(os.getpid())}; "
              f"p = subprocess.Popen([sys.executable, '-c', {child!r}], env=env); print(p.pid, flush=True); "
              "time.sleep(120)")
    sup = subprocess.Popen([sys.executable, "-c", parent], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                           start_new_session=True)
    kid = int(sup.stdout.readline())
    try:
        wait_until(ready.exists, timeout=30, what="the child to follow its supervisor")
        sup.kill()
        sup.wait()
        assert running(kid), "the child should outlive the SIGTERM it ignores, for a while"
        wait_until(lambda: not running(kid), timeout=ORPHAN_GRACE_S + 20, what="the orphan to end itself")
    finally:
        if sup.poll() is None:
            sup.kill()
        if running(kid):
            os.kill(kid, signal.SIGKILL)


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


@pytest.mark.timeout(60)
def test_the_warm_spare_becomes_the_next_qnav_command(tmp_path):
    """A supervisor with a spare: the spare reports ready after its imports,
    the next qnav command started is that very process (same pid), with its
    output in the command's log, and a new spare follows."""
    from tests.support.wait import wait_until

    sup = Supervisor(log_dir=str(tmp_path / "logs"), spare=True)
    try:
        sup._last_start = 0.0
        sup.tend()
        spare_pid = sup._spare.pid
        wait_until(sup.spare_ready, 30, "the spare's imports")
        child = sup.start("export", qnav_cmd("schemas", "export", str(tmp_path / "schemas")))
        assert child.from_spare and child.proc.pid == spare_pid
        assert child.proc.wait(timeout=30) == 0
        assert "wrote" in (tmp_path / "logs" / "export.log").read_text()
        assert any(p.suffix == ".json" for p in (tmp_path / "schemas").iterdir())
        not_qnav = sup.start("plain", ["/bin/true"])  # not a qnav command: never a spare
        assert not not_qnav.from_spare and sup._spare is None
        sup._last_start = 0.0
        sup.tend()
        assert sup._spare is not None and sup._spare.pid != spare_pid
    finally:
        sup.stop_all()
    assert sup._spare is None
