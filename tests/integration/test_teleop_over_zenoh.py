"""Teleoperation over Zenoh: ``qnav teleop`` overrides the Pilot through a
Coordinator process, and releasing gives the motion back."""
from __future__ import annotations

import os
import signal
import subprocess
import threading
import time

import pytest

from schemas import keys
from schemas.messages import Bid, Decision, Move
from services.launch.supervisor import Supervisor, free_port, qnav_cmd, wait_port
from services.runtime.bus import ZenohBus
from tests.support.paths import ROOT


@pytest.mark.timeout(60)
def test_teleop_overrides_the_pilot_through_a_coordinator_process_and_release_gives_it_back():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor()
    bus = None
    tele = None
    stop = threading.Event()
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        sup.start("coordinator", qnav_cmd("service", "coordinator", "--connect", ep))
        bus = ZenohBus(connect=[ep])
        lock = threading.Lock()
        winners: list[tuple[float, str | None, str | None]] = []

        def on_decision(k, p, a):
            d = Decision.model_validate_json(p)
            if d.resource == "motion":
                with lock:
                    winners.append((time.monotonic(), d.winner, d.action.kind if d.action else None))

        bus.subscribe(keys.key("r1", "coordinator", "decision"), on_decision)

        def pilot_like():  # the Pilot's avoidance bid, 0.95, at 10 Hz
            seq = 0
            while not stop.is_set():
                b = Bid(stamp=time.time(), sender="pilot", seq=seq, bidder="pilot", resource="motion",
                        action=Move(direction=0.5, speed=0.6), value=0.95, ttl=0.5)
                bus.publish(keys.key("r1", "pilot", "bid"), b.model_dump_json().encode())
                seq += 1
                stop.wait(0.1)

        threading.Thread(target=pilot_like, daemon=True).start()

        def wait_for(winner, kind=None, timeout=15.0, since=0.0):
            end = time.monotonic() + timeout
            while time.monotonic() < end:
                with lock:
                    recent = [w for w in winners if w[0] > since]
                if len(recent) >= 3 and all(w[1] == winner and (kind is None or w[2] == kind) for w in recent[-3:]):
                    return True
                time.sleep(0.05)
            return False

        assert wait_for("pilot"), winners[-5:]
        tele = subprocess.Popen(qnav_cmd("teleop", "--connect", ep, "--quiet"), cwd=ROOT, stdin=subprocess.PIPE,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
        tele.stdin.write("w\n")
        tele.stdin.flush()
        assert wait_for("teleop", "move"), winners[-5:]
        t = time.monotonic()
        tele.stdin.write("s\n")
        tele.stdin.flush()
        assert wait_for("teleop", "stop", since=t), winners[-5:]
        t = time.monotonic()
        tele.stdin.write("x\n")
        tele.stdin.flush()
        assert wait_for("pilot", since=t), winners[-5:]
        # released within the bid's time-to-live (0.3 s) plus a decision period, generous for a loaded machine
        with lock:
            first_pilot = next(w[0] for w in winners if w[0] > t and w[1] == "pilot")
        assert first_pilot - t < 2.0
        tele.stdin.write("q\n")
        tele.stdin.flush()
        assert tele.wait(timeout=10) == 0
        assert sup.poll() == {}
    finally:
        stop.set()
        if tele is not None and tele.poll() is None:
            os.killpg(tele.pid, signal.SIGKILL)
            tele.wait()
        if tele is not None:
            tele.stdin.close()
            tele.stdout.close()
            tele.stderr.close()
        if bus is not None:
            bus.close()
        sup.stop_all()
