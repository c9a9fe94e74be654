"""Waiting on a Zenoh bus for what a test needs before it goes on: a
service's liveliness token, a subscriber the router knows of."""
from __future__ import annotations

import threading
import time

from schemas import keys


class Alive:
    """The liveliness tokens under ``qnav/<robot>/alive/*`` as a bus sees them."""

    def __init__(self, bus, robot: str = "r1") -> None:
        self.robot = robot
        self._cond = threading.Condition()
        self.alive: set[str] = set()
        self.gone: dict[str, float] = {}   # token -> monotonic time it was last seen to drop
        bus.watch_alive(f"{keys.ROOT}/{robot}/alive/*", self._on)

    def _on(self, key: str, up: bool) -> None:
        with self._cond:
            if up:
                self.alive.add(key)
            else:
                self.alive.discard(key)
                self.gone[key] = time.monotonic()
            self._cond.notify_all()

    def _wait(self, pred, timeout: float, what: str) -> None:
        with self._cond:
            if not self._cond.wait_for(pred, timeout):
                raise AssertionError(f"{what} within {timeout} s (alive: {sorted(self.alive)})")

    def wait_up(self, *services: str, timeout: float = 30.0) -> None:
        """Until every one of ``services`` has its token."""
        want = {keys.alive_key(self.robot, s) for s in services}
        self._wait(lambda: want <= self.alive, timeout, f"{', '.join(services)} not alive")

    def wait_down(self, service: str, timeout: float = 10.0) -> None:
        """Until ``service``'s token is gone."""
        k = keys.alive_key(self.robot, service)
        self._wait(lambda: k not in self.alive, timeout, f"{service} still alive")


def wait_matched(bus, key: str, timeout: float = 10.0) -> None:
    """Until the router knows of a subscriber (another process's) for ``key``:
    what a publisher on ``key`` publishes from now on reaches it."""
    pub = bus.session.declare_publisher(key)
    try:
        end = time.monotonic() + timeout
        while not pub.matching_status.matching:
            if time.monotonic() > end:
                raise AssertionError(f"no subscriber for {key} within {timeout} s")
            time.sleep(0.02)
    finally:
        pub.undeclare()
