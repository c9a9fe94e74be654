"""Lifecycle states on the bus (issue 15): a real-time service process says
starting, active, draining, stopped, in that order; the Pilot (it owns
motion) sends a stop when it deactivates, as Nav2's deactivate does; a swap
brings the new process to active before the old one drains, and the old one
then sends no stop (it would cut its successor's commands)."""
from __future__ import annotations

import signal
import threading
import time

import pytest

from schemas.messages import MotionCommand, ServiceStatus
from services.launch.supervisor import Supervisor, free_port, qnav_cmd, wait_port
from services.launch.swap import SwapHandler, request_swap
from services.runtime.bus import ZenohBus


class Trace:
    """Every pilot status and command, in arrival order."""

    def __init__(self, bus) -> None:
        self.lock = threading.Lock()
        self.events: list[tuple] = []  # ("status", pid, lifecycle) or ("cmd", sender, v, w)
        # one subscriber: zenoh calls two subscribers' callbacks in no order between them
        bus.subscribe("qnav/r1/pilot/**", self._sample)

    def _sample(self, k, p, a) -> None:
        if k.endswith("/status"):
            self._status(p)
        elif k.endswith("/cmd_vel"):
            self._cmd(p)

    def _status(self, p) -> None:
        st = ServiceStatus.model_validate_json(p)
        with self.lock:
            self.events.append(("status", st.pid, st.lifecycle))

    def _cmd(self, p) -> None:
        m = MotionCommand.model_validate_json(p)
        with self.lock:
            self.events.append(("cmd", m.v, m.w))

    def states(self, pid: int) -> list[str]:
        """The lifecycle states ``pid`` went through (repeats of one state folded)."""
        with self.lock:
            seq = [e[2] for e in self.events if e[0] == "status" and e[1] == pid]
        return [s for i, s in enumerate(seq) if i == 0 or seq[i - 1] != s]

    def wait(self, pid: int, state: str, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if state in self.states(pid):
                return
            time.sleep(0.02)
        raise AssertionError(f"pid {pid} never said {state}: {self.states(pid)}")

    def between(self, pid: int, first: str, last: str) -> list[tuple]:
        """The events after ``pid``'s first ``first`` status and before its ``last`` one."""
        with self.lock:
            ev = list(self.events)
        i = next(n for n, e in enumerate(ev) if e[:3] == ("status", pid, first))
        j = next(n for n, e in enumerate(ev) if e[:3] == ("status", pid, last))
        return ev[i + 1:j]


@pytest.mark.timeout(120)
def test_states_in_order_a_stop_on_deactivate_and_a_swap_active_before_the_old_drains():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor()
    buses = []
    stop = threading.Event()
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        bus = ZenohBus(connect=[ep])
        buses.append(bus)
        trace = Trace(bus)
        cmd = qnav_cmd("service", "pilot", "--connect", ep, "--clock", "realtime")

        # started and stopped (SIGTERM, what qnav up, docker and systemd send)
        first = sup.start("pilot", cmd).proc.pid
        trace.wait(first, "active")
        sup.stop("pilot", sig=signal.SIGTERM)
        trace.wait(first, "stopped", timeout=10)
        assert trace.states(first) == ["starting", "active", "draining", "stopped"]
        stops = [e for e in trace.between(first, "draining", "stopped") if e[0] == "cmd"]
        assert stops == [("cmd", 0.0, 0.0)], stops

        # swapped: the new process is active before the old one drains, and the old one sends no stop
        old = sup.start("pilot", cmd).proc.pid
        trace.wait(old, "active")
        handler = SwapHandler(bus, sup)

        def tend() -> None:
            while not stop.is_set():
                handler.poll()
                stop.wait(0.01)

        threading.Thread(target=tend, daemon=True).start()
        asker = ZenohBus(connect=[ep])
        buses.append(asker)
        rep = request_swap(asker, "pilot", timeout=30)
        assert rep is not None and rep.ok and rep.old_pid == old, rep
        new = rep.new_pid
        trace.wait(old, "stopped", timeout=10)
        assert trace.states(old) == ["starting", "active", "draining", "stopped"]
        assert trace.states(new)[:2] == ["starting", "active"]
        with trace.lock:
            ev = list(trace.events)
        assert ev.index(("status", new, "active")) < ev.index(("status", old, "draining"))
        assert not [e for e in trace.between(old, "draining", "stopped") if e[0] == "cmd"]
    finally:
        stop.set()
        for b in buses:
            b.close()
        sup.stop_all()
