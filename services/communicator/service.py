"""The Communicator (paper section 5.5): the Navigation system's voice.

It selects the best motion bid and the best look bid among the navigation
agents and forwards them to the Coordinator as the Navigation system's
bids, keeping the original bid's remaining time-to-live (so a dead agent's
bid goes stale downstream when it goes stale here) and naming the agent it
speaks for.  It is the navigation-level coordinator: an
:class:`~services.coordinator.service.ArbitrationService`.
"""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict

from schemas.messages import Bid
from services.coordinator.service import ArbitrationService, Caps, caps_field
from services.runtime.service import Context


class CommunicatorParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    caps: Caps = caps_field({"target_tracker": 0.8, "risk_manager": 0.8, "rescuer": 0.9}, "navigation agents")


class Communicator(ArbitrationService):
    name = "communicator"
    inputs = ("*/nav_bid",)
    outputs = ("decision", "bid")
    period = 0.1
    Params = CommunicatorParams

    def forward(self, ctx: Context, bid: Bid, ttl: float) -> None:
        """The Navigation system's bid to the Coordinator, naming the agent it speaks for."""
        ctx.publish("bid", Bid, bidder=ctx.name, resource=bid.resource, action=bid.action, value=bid.value, ttl=ttl,
                    origin=bid.bidder)
