"""The Coordinator: robot-level arbitration (paper section 4, Figs. 13-14).

It takes the bids of the Pilot, of the Navigation system (forwarded by the
Communicator) and of any other robot-level system (e.g. teleoperation) for
the two resources, motion and camera, and at a fixed rate engages the
Pilot's motion service and the Vision system's camera service with the
highest live bid of each.  Each decision is published with its winner (and
the agent the winner spoke for), so a run can count winning bids per agent.

:class:`ArbitrationService` is the service shape of the pure
:class:`~services.core.arbiter.Arbiter`, shared with the Communicator (the
navigation-level coordinator).
"""
from __future__ import annotations

from typing import Annotated

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import Bid, Decision, Name
from services.core.arbiter import Arbiter
from services.runtime import params as P
from services.runtime import security
from services.runtime.service import Context, Service

# bidder -> the highest bid it may make: a bid is at most 1.0, so is a cap
Caps = dict[Name, Annotated[float, Field(ge=0.0, le=1.0)]]


def caps_field(default: dict[str, float], what: str):
    """The arbiters' ``caps`` parameter: each in [0, 1]; at run time they can
    only be lowered (no new bidder, none above its start value: a set that
    would let a bidder outbid what the start configuration allowed is
    refused, see :func:`services.runtime.params.check_lower_only`)."""
    return Field(default_factory=lambda: dict(default),
                 description=f"{what} and the highest bid each may make (0..1); others are refused. At run time "
                             "caps can only be lowered: no new bidder, none above its start value",
                 json_schema_extra={"run_time": P.LOWER_ONLY})


class ArbitrationService(Service):
    """A service that arbitrates bids (the Coordinator, the Communicator).

    Its ``Params`` has ``caps``: bidder -> highest bid.  At each tick it
    publishes one :class:`Decision` per resource with the winner (and the
    agent the winner speaks for) and calls :meth:`forward` with the winning
    bid, for a forwarder to pass on."""

    outputs = ("decision",)

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self.arbiter = Arbiter(self.p.caps)
        self._override: dict[str, str | None] = {}  # resource -> the operator-role bidder holding it

    def _log_override(self, ctx: Context, resource: str, bidder: str | None) -> None:
        """An operator's bid (teleoperation) taking or leaving a resource is an operator action: logged with who."""
        try:
            holder = bidder if bidder is not None and security.is_operator(bidder) else None
        except security.SecurityError:
            holder = None
        was = self._override.get(resource)
        if holder != was:
            self._override[resource] = holder
            if holder is not None:
                ctx.log.warning("operator action: %s holds %s (its bids override the others)", holder, resource)
            else:
                ctx.log.warning("operator action ended: %s no longer holds %s", was, resource)

    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> bool:
        if not isinstance(msg, Bid):
            return False
        reason = self.arbiter.offer(ctx.now, sender, msg)
        if reason:
            ctx.reject(f"{ctx.robot}/{topic}", sender, reason, f"bidder={msg.bidder} value={msg.value}")
            return False
        return self.arbiter.changes_outcome(ctx.now, msg)

    def on_tick(self, ctx: Context) -> None:
        for resource in ("motion", "camera"):
            held, n = self.arbiter.winner(ctx.now, resource)
            self.arbiter.mark(resource, held)
            self._log_override(ctx, resource, None if held is None else held.bid.bidder)
            if held is None:
                ctx.publish("decision", Decision, resource=resource, candidates=0)
                continue
            b = held.bid
            ttl = max(1e-3, held.expires - ctx.now)
            ctx.publish("decision", Decision, resource=resource, winner=b.bidder, origin=b.origin or b.bidder,
                        action=b.action, value=b.value, ttl=ttl, candidates=n)
            self.forward(ctx, b, ttl)
        self.arbiter.prune(ctx.now)

    def forward(self, ctx: Context, bid: Bid, ttl: float) -> None:
        """Pass the winning bid on (``ttl``: what remains of its time-to-live)."""

    def on_params_changed(self, ctx: Context, name: str) -> None:
        """New caps take effect at once: a held bid whose bidder is gone or now over its cap is dropped."""
        if name == "caps":
            self.arbiter.set_caps(self.p.caps)

    def status_extra(self) -> dict[str, int]:
        return {"bids": self.arbiter.accepted}


class CoordinatorParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    caps: Caps = caps_field({"pilot": 0.95, "communicator": 0.9, "teleop": 1.0}, "robot-level bidders")


class Coordinator(ArbitrationService):
    name = "coordinator"
    inputs = ("*/bid",)
    outputs = ("decision",)
    period = 0.1
    Params = CoordinatorParams
