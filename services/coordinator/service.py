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

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import Bid, Decision
from services.core.arbiter import Arbiter
from services.runtime.service import Context, Service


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
    caps: dict[str, float] = Field(
        default_factory=lambda: {"pilot": 0.95, "communicator": 0.9, "teleop": 1.0},
        description="robot-level bidders and the highest bid each may make; others are refused")


class Coordinator(ArbitrationService):
    name = "coordinator"
    inputs = ("*/bid",)
    outputs = ("decision",)
    period = 0.1
    Params = CoordinatorParams
