"""The lockstep conductor: the simulator's clock for deterministic runs.

It publishes ``Tick(t)`` carrying the manifest of what every participant
published at t-1 (key -> count), and waits for every participant's
``TickDone(t)`` before publishing t+1.  A participant therefore knows when
it holds the complete set of messages stamped t-1, whatever the transport's
arrival order, and a run is a pure function of the scenario and the seed.
"""
from __future__ import annotations

import logging
from collections import Counter
from typing import Callable

from pydantic import ValidationError

from schemas import keys
from services.core.robot import STEP_S
from schemas.messages import Tick, TickDone

from .bus import Encoded

log = logging.getLogger("qnav.lockstep")


class Conductor:
    def __init__(self, bus, participants: list[str], *, robot: str = "r1", dt: float = STEP_S,
                 max_ticks: int | None = None, enqueue: Callable | None = None) -> None:
        if not participants:
            raise ValueError("a lockstep run needs at least one participant")
        self.bus = bus
        self.robot = robot
        self.dt = dt
        self.participants = sorted(set(participants))
        self.max_ticks = max_ticks
        self.t = -1
        self.stopping = False
        self.finished = False
        self._done: dict[str, dict[str, int]] = {}
        self._key = keys.TOPICS["clock/tick"].key(robot)
        self._enqueue = enqueue or (lambda c, k, p, a: c.handle(k, p, a))
        self._seq = 0
        self.tick_wall: list[float] = []
        self._carry = bool(getattr(bus, "carries_messages", False))

    def open(self) -> None:
        self.bus.subscribe(f"{keys.ROOT}/{self.robot}/*/done", lambda k, p, a: self._enqueue(self, k, p, a))

    def begin(self) -> None:
        self._publish(0, {}, False)

    @property
    def ending(self) -> bool:
        """The stop tick is out: participants leaving now is the run's end."""
        return self.finished or self._last_was_stop

    def request_stop(self) -> None:
        self.stopping = True

    def _publish(self, t: int, manifest: dict[str, int], stop: bool) -> None:
        self.t = t
        self._done = {}
        msg = Tick(stamp=t * self.dt, sender="clock", seq=self._seq, tick=t, dt=self.dt, manifest=manifest, stop=stop)
        self._seq += 1
        data = msg.model_dump_json().encode()
        self.bus.publish(self._key, Encoded.of(data, msg) if self._carry else data)

    def handle(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        try:
            done = payload.msg if type(payload) is Encoded else None
            if type(done) is not TickDone:      # not built (and validated) in this process
                done = TickDone.model_validate_json(payload)
        except ValidationError as e:
            log.warning("conductor: dropped message key=%s reason=%s", key, e.errors()[0].get("type"))
            return
        if done.sender not in self.participants or done.tick != self.t or self.finished:
            return
        self._done[done.sender] = done.published
        if len(self._done) < len(self.participants):
            return
        if self._last_was_stop:
            self.finished = True
            return
        manifest: Counter[str] = Counter()
        for pub in self._done.values():
            manifest.update(pub)
        t = self.t + 1
        stop = self.stopping or (self.max_ticks is not None and t >= self.max_ticks)
        self._last_was_stop = stop
        self._publish(t, dict(sorted(manifest.items())), stop)

    _last_was_stop = False
