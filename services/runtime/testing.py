"""Drive one service in a test, with no bus and no node.

:class:`Harness` gives a service a real :class:`~services.runtime.service.Context`
(its name, robot, seed and seeded generator) with a clock the test sets,
and records what the service does with it:

* every publication, built as the node builds it
  (``model(stamp=now, sender=name, seq=n, **fields)``, so the message is
  validated), refused like the node refuses it when the topic is not among
  the service's declared ``outputs`` (:data:`~services.runtime.service.RUNTIME_OUTPUTS`
  excepted) or, stricter than the node, when the model is not the topic's
  model in :data:`schemas.keys.TOPICS` (every receiver would drop it);
* every :meth:`Context.reject <services.runtime.service.Context.reject>`.

It checks the service's declarations at once
(:func:`~services.runtime.service.check_declarations`, as a node does before
it starts a service) and calls ``start`` as a node's ``open`` does.

Example::

    from schemas.messages import Sightings
    from services.runtime.testing import Harness
    from services.target_tracker import TargetTracker

    h = Harness(TargetTracker({"target": 7}))
    h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(...,)))
    h.tick()                                   # on_tick at the current time
    assert h.last("tracking").imprecision == 0.0
    bids = h.take("nav_bid")                   # the bids since the last take, now forgotten
    h.advance(0.5)                             # the clock moves on half a second
    h.tick()

Errors in the service (an exception in ``on_message`` or ``on_tick``) are
not caught as the node catches them: they fail the test.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, NamedTuple

from schemas import keys
from schemas.messages import Msg
from services.core.robot import STEP_S
from services.runtime import params as P
from services.runtime.service import RUNTIME_OUTPUTS, Context, Service, check_declarations


class Published(NamedTuple):
    """One publication: the topic (under the service's name), the model, the
    message built and validated, and the binary payload (None for most topics)."""

    topic: str
    model: type[Msg]
    msg: Msg
    payload: bytes | None


@dataclass(frozen=True)
class Rejected:
    """One message the service dropped with ``ctx.reject``."""

    key: str
    sender: str
    reason: str
    detail: str = ""


class Harness:
    """One service with a real context, a settable clock and captured output.

    ``now`` is the context's time in seconds; ``tick_no`` its lockstep tick
    (``ctx.tick``; None: a real-time clock, the default).  With
    ``lockstep=True`` the tick starts at 0 and :meth:`advance` moves by whole
    steps, keeping ``now == tick_no * dt``.
    """

    def __init__(self, service: Service, *, robot: str = "r1", seed: int = 0, name: str | None = None,
                 now: float = 0.0, lockstep: bool = False, dt: float = STEP_S, start: bool = True) -> None:
        problems = check_declarations(type(service))
        if problems:
            raise ValueError("; ".join(problems))
        self.service = service
        self.robot = keys.check_chunk(robot, "robot name")
        self.name = keys.check_chunk(name or service.name, "service name")
        self.dt = dt
        self.ctx = Context(self.name, robot, seed, self._publish, rejecter=self._reject)
        self.ctx.now = float(now)
        self.ctx.tick = 0 if lockstep else None
        self.published: list[Published] = []
        self.rejects: list[Rejected] = []
        self._outputs = frozenset(service.outputs) | RUNTIME_OUTPUTS
        self._seq: dict[str, int] = {}
        self._taken: dict[str, int] = {}  # per topic, how many messages take() returned
        if start:
            service.start(self.ctx)

    # ------------------------------------------------------------------ clock
    @property
    def now(self) -> float:
        return self.ctx.now

    @now.setter
    def now(self, value: float) -> None:
        self.ctx.now = float(value)

    @property
    def tick_no(self) -> int | None:
        """The lockstep tick (``ctx.tick``); None on a real-time clock."""
        return self.ctx.tick

    @tick_no.setter
    def tick_no(self, value: int | None) -> None:
        self.ctx.tick = value
        if value is not None:
            self.ctx.now = value * self.dt

    def advance(self, dt: float) -> float:
        """Move the clock on by ``dt`` seconds (a lockstep clock by whole ticks); the new time."""
        if self.ctx.tick is None:
            self.ctx.now += dt
        else:
            self.tick_no = self.ctx.tick + round(dt / self.dt)
        return self.ctx.now

    def tick(self) -> None:
        """Call the service's ``on_tick`` at the current time."""
        self.service.on_tick(self.ctx)

    # --------------------------------------------------------------- messages
    def deliver(self, topic: str, sender: str, msg: Msg, payload: bytes | None = None) -> bool:
        """Hand ``msg`` to ``on_message`` as the node would: ``topic`` is the
        ``<service>/<topic>`` path (``"vision/sightings"``, ``"pilot/bid"``)
        of a key the service subscribes to, ``msg`` of that topic's model.
        A message whose header names another sender is rejected
        (``sender_mismatch``) and not delivered, as the node does.
        Returns what ``on_message`` returned (True: act at once)."""
        key = keys.key(self.robot, sender, topic.split("/", 1)[1] if "/" in topic else topic)
        t = keys.topic_for_key(key)
        if t is None or topic.split("/", 1)[0] != sender:
            raise ValueError(f"{topic!r} from {sender!r} is no topic of schemas/keys.py")
        if not any(keys.keyexpr_matches(f"{keys.ROOT}/{self.robot}/{i}", key) for i in self.service.inputs):
            raise ValueError(f"{self.name} does not subscribe to {topic!r} (inputs: {list(self.service.inputs)})")
        if type(msg) is not t.model:
            raise TypeError(f"{topic!r} carries {t.model.__name__}, not {type(msg).__name__}")
        if msg.sender != sender:
            self._reject(key, sender, "sender_mismatch", f"header says {msg.sender!r}")
            return False
        return bool(self.service.on_message(self.ctx, topic, sender, msg, payload if t.binary else None))

    def query(self, name: str, request: Msg | None = None) -> Msg | None:
        """Ask one of the service's ``queries``; its reply, built and validated
        as the node builds it (None: no answer)."""
        if name not in self.service.queries:
            raise ValueError(f"{self.name} answers no query {name!r} (queries: {list(self.service.queries)})")
        q = keys.QUERIES[f"{self.service.name}/{name}"]
        if (q.request is None) != (request is None) or (request is not None and type(request) is not q.request):
            want = q.request.__name__ if q.request else "no request"
            raise TypeError(f"query {name!r} takes {want}, not {type(request).__name__}")
        res = self.service.on_query(self.ctx, name, request)
        if res is None:
            return None
        model, fields = res
        if model is not q.reply:
            raise TypeError(f"query {name!r} answers {q.reply.__name__}, not {model.__name__}")
        return model(stamp=self.ctx.now, sender=self.name, seq=0, **fields)

    def set_param(self, name: str, value: Any) -> str:
        """Set a parameter as ``qnav param set`` does (validated by the model,
        then ``on_params_changed``); the top-level parameter changed."""
        changed = P.set_param(self.service.p, self.name, name, value)
        self.service.on_params_changed(self.ctx, changed)
        return changed

    # ------------------------------------------------------------ publications
    def messages(self, topic: str) -> list[Msg]:
        """Every message published on ``topic`` so far (taken or not), oldest first."""
        return [p.msg for p in self.published if p.topic == topic]

    def last(self, topic: str) -> Msg | None:
        """The latest message published on ``topic`` (None: none yet)."""
        for p in reversed(self.published):
            if p.topic == topic:
                return p.msg
        return None

    def take(self, topic: str) -> list[Msg]:
        """The messages published on ``topic`` since the last ``take`` of it, oldest first."""
        got = self.messages(topic)[self._taken.get(topic, 0):]
        self._taken[topic] = self._taken.get(topic, 0) + len(got)
        return got

    def topics(self) -> list[str]:
        """The topics published on so far, in order of first publication."""
        return list(dict.fromkeys(p.topic for p in self.published))

    # --------------------------------------------------------------- internals
    def _publish(self, topic: str, model: type[Msg], payload: bytes | None, fields: dict[str, Any]) -> Msg:
        if topic not in self._outputs:
            raise ValueError(f"{self.name}: publishes {topic!r}, which is not among its declared outputs "
                             f"{sorted(self.service.outputs)}")
        t = keys.topic_for_key(keys.key(self.robot, self.name, topic))
        if t is None or t.model is not model:
            want = t.model.__name__ if t else "nothing"
            raise TypeError(f"{self.name}: publishes {model.__name__} on {topic!r}, which carries {want}")
        seq = self._seq.get(topic, 0)
        self._seq[topic] = seq + 1
        msg = model(stamp=self.ctx.now, sender=self.name, seq=seq, **fields)
        self.published.append(Published(topic, model, msg, payload))
        return msg

    def _reject(self, key: str, sender: str, reason: str, detail: str = "") -> None:
        self.rejects.append(Rejected(key, sender, reason, detail))
