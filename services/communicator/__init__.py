"""The Communicator (paper section 5.5): the Navigation system's voice.

It selects the best motion bid and the best look bid among the navigation
agents and forwards them to the Coordinator as the Navigation system's
bids, keeping the original bid's remaining time-to-live (so a dead agent's
bid goes stale downstream when it goes stale here) and naming the agent it
speaks for.
"""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import Bid, Decision
from services.core.arbiter import Arbiter
from services.runtime.service import Context, Service


class CommunicatorParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    caps: dict[str, float] = Field(
        default_factory=lambda: {"target_tracker": 0.8, "risk_manager": 0.8, "rescuer": 0.9, "map_manager": 0.8},
        description="navigation agents and the highest bid each may make; others are refused")


class Communicator(Service):
    name = "communicator"
    inputs = ("*/nav_bid",)
    period = 0.1
    Params = CommunicatorParams

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self.arbiter = Arbiter(self.p.caps)

    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, Bid):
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
            ctx.publish("decision", Decision, resource=resource, winner=b.bidder, origin=b.bidder, action=b.action,
                        value=b.value, ttl=ttl, candidates=n)
            ctx.publish("bid", Bid, bidder=ctx.name, resource=resource, action=b.action, value=b.value, ttl=ttl,
                        origin=b.bidder)
        self.arbiter.prune(ctx.now)

    def on_params_changed(self, ctx: Context, name: str) -> None:
        """New caps take effect at once: a held bid whose bidder is gone or now over its cap is dropped."""
        if name == "caps":
            self.arbiter.caps = dict(self.p.caps)
            for k in [k for k, h in self.arbiter.held.items()
                      if h.bid.value > self.arbiter.caps.get(h.bid.bidder, -1.0) + 1e-12]:
                del self.arbiter.held[k]

    def status_extra(self) -> dict[str, int]:
        return {"bids": self.arbiter.accepted}
