"""The Coordinator: robot-level arbitration (paper section 4, Figs. 13-14).

It takes the bids of the Pilot, of the Navigation system (forwarded by the
Communicator) and of any other robot-level system (e.g. teleoperation) for
the two resources, motion and camera, and at a fixed rate engages the
Pilot's motion service and the Vision system's camera service with the
highest live bid of each.  Each decision is published with its winner (and
the agent the winner spoke for), so a run can count winning bids per agent.
"""
from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

from services.core.arbiter import ArbitrationService


class CoordinatorParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    caps: dict[str, float] = Field(
        default_factory=lambda: {"pilot": 0.95, "communicator": 0.9, "teleop": 1.0},
        description="robot-level bidders and the highest bid each may make; others are refused")


class Coordinator(ArbitrationService):
    name = "coordinator"
    inputs = ("*/bid",)
    period = 0.1
    Params = CoordinatorParams
