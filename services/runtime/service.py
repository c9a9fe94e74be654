"""The base class of every service's logic, with no transport in it.

A service declares the topics it consumes (``inputs``: key expressions below
``qnav/<robot>/``, e.g. ``"vision/sightings"`` or ``"*/nav_bid"``) and the
topics it publishes (``outputs``: topic names under its own name, e.g.
``"sightings"`` or ``"nav_bid"``); the runtime checks both against
:data:`schemas.keys.TOPICS` when it starts the service, refuses to publish
an undeclared topic, and ``qnav graph`` draws the graph from them.  It handles
each message in :meth:`Service.on_message`, and does its periodic work in
:meth:`Service.on_tick`.  It publishes through the :class:`Context` it is
given, which fills each message's header.  Its parameters are one typed
pydantic model, ``Params``, with documented defaults.

The runtime calls, in this order, ``start`` once, then for each step the
messages of the previous step (in lockstep: all of them, sorted by key and
sequence number) and ``on_tick`` when its period is due, and ``stop`` once.
"""
from __future__ import annotations

import logging
import zlib
from typing import Any, ClassVar

from typing import TYPE_CHECKING

from pydantic import BaseModel, ConfigDict

from schemas import keys
from schemas.messages import Msg

if TYPE_CHECKING:  # numpy is imported only by services that draw random numbers
    import numpy as np


class NoParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)


def service_rng(seed: int, name: str) -> "np.random.Generator":
    """The random generator of a service: seeded from the trial seed and the
    service's name, so every run with one seed draws the same numbers."""
    import numpy as np

    return np.random.default_rng([int(seed) & 0xFFFFFFFF, zlib.crc32(name.encode())])


class Context:
    """What a service sees of the world: the clock, its generator, a logger,
    and ``publish``.  Filled by the node that hosts the service."""

    def __init__(self, name: str, robot: str, seed: int, publisher, rejecter=None) -> None:
        self.name = name
        self.robot = robot
        self.seed = seed
        self._rng = None
        self.now = 0.0
        self.tick: int | None = None
        self.log = logging.getLogger(f"qnav.{name}")
        self._publisher = publisher
        self._rejecter = rejecter

    @property
    def rng(self) -> "np.random.Generator":
        """This service's generator (made on first use, from the seed and the name)."""
        if self._rng is None:
            self._rng = service_rng(self.seed, self.name)
        return self._rng

    def publish(self, topic: str, model: type[Msg], payload: bytes | None = None, **fields: Any) -> Msg:
        """Publish ``model(**fields)`` on ``qnav/<robot>/<this service>/<topic>``."""
        return self._publisher(topic, model, payload, fields)

    def reject(self, key: str, sender: str, reason: str, detail: str = "") -> None:
        """Drop a message the service finds invalid in its own terms (an
        unknown bidder, a frame of the wrong size): it is logged once and
        counted in the service's status like a message that failed validation."""
        if self._rejecter is not None:
            self._rejecter(key, sender, reason, detail)
        else:
            self.log.warning("dropped message key=%s sender=%s reason=%s %s", key, sender, reason, detail)


class Service:
    """Subclass this; override what you need."""

    name: ClassVar[str] = "service"
    inputs: ClassVar[tuple[str, ...]] = ()
    # topics this service publishes, under its own name (``status``, ``done``
    # and ``param_reply`` are the runtime's and need not be listed)
    outputs: ClassVar[tuple[str, ...]] = ()
    period: ClassVar[float | None] = None  # seconds between on_tick; None = every step
    Params: ClassVar[type[BaseModel]] = NoParams
    # questions answered at once in real time (see schemas.keys.QUERIES):
    # the runtime calls on_query(ctx, name, request) on the service's thread
    queries: ClassVar[tuple[str, ...]] = ()

    def __init__(self, params: BaseModel | dict | None = None) -> None:
        if isinstance(params, BaseModel):
            self.p = params
        else:
            self.p = self.Params(**(params or {}))

    def start(self, ctx: Context) -> None:
        pass

    def on_message(self, ctx: Context, topic: str, sender: str, msg: Msg, payload: bytes | None) -> bool | None:
        """``topic`` is ``<service>/<topic>`` of the key, ``sender`` its service chunk.

        Return True when the message changes what the service would do, so
        that on a real-time clock ``on_tick`` runs at once instead of at the
        next period (a lockstep run ticks every step anyway)."""

    def on_tick(self, ctx: Context) -> None:
        pass

    def on_query(self, ctx: Context, name: str, request: Msg | None) -> tuple[type[Msg], dict] | None:
        """Answer a query: the reply's model and fields (None: no answer)."""
        return None

    def on_params_changed(self, ctx: Context, name: str) -> None:
        """Called after a run-time parameter set (``qnav param set``) changed
        ``name`` in ``self.p``; rebuild whatever state derives from it."""

    def stop(self, ctx: Context) -> None:
        pass

    def status_extra(self) -> dict[str, int]:
        """Counters a service adds to its status (e.g. ``bids``, ``answered``);
        every one of them travels in :class:`~schemas.messages.ServiceStatus`."""
        return {}


# topics every node publishes for its service: they need not be declared
RUNTIME_OUTPUTS = frozenset({"status", "done", "param_reply"})


def check_declarations(cls: type[Service], name: str | None = None) -> list[str]:
    """What is wrong with a service's declared ``inputs`` and ``outputs``
    against the wire contract, :data:`schemas.keys.TOPICS` ([] when nothing is)."""
    name = name or cls.name
    problems = []
    for out in cls.outputs:
        if out in RUNTIME_OUTPUTS:
            problems.append(f"{name}: output {out!r} is the runtime's, not the service's")
        elif f"{name}/{out}" not in keys.TOPICS and f"*/{out}" not in keys.TOPICS:
            problems.append(f"{name}: output {out!r} is not a topic of {name} in schemas/keys.py")
    for inp in cls.inputs:
        if not any(keys.keyexpr_matches(inp, t) or keys.keyexpr_matches(t, inp) for t in keys.TOPICS):
            problems.append(f"{name}: input {inp!r} matches no topic in schemas/keys.py")
    return problems
