"""The Risk Manager (paper section 5.3): keeps the risk of losing the target low.

The risk, equation (9), combines the landmarks whose location is known
ahead of the robot (set A: within 45 degrees of the direction of motion)
and around it (set B: the others), and their collinearity quality q_A, q_B
computed by the Map Manager:

    R = 1 - min(1, q_A (|A|/6)^gamma_A + q_B (|B|/6)^gamma_B)

It bids to look at a random direction ahead, eq. (10), ``gamma_r R``, while
|A| < 6, and otherwise to look at a random direction around, eq. (11),
``gamma_r R^2``, while |B| < 6 (of the two, the Communicator would always
choose the first, so only the one that can win is sent).  A look direction
is held for ``dwell_s`` so the camera gets there and Vision confirms what
it sees.
"""
from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import Bid, Decision, Look, MapReply, MapRequest, Sightings
from services.core.fuzzy import wrap_atan2
from services.core.landmarks import Landmarks
from services.core.robot import clip_pan
from services.runtime.service import Context, Service


def risk(n_ahead: int, n_around: int, q_ahead: float, q_around: float, gamma_a: float, gamma_b: float) -> float:
    """Equation (9)."""
    return 1.0 - min(1.0, q_ahead * (n_ahead / 6.0) ** gamma_a + q_around * (n_around / 6.0) ** gamma_b)


class RiskManagerParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    gamma_a: float = Field(default=0.4258, gt=0, description="eq. (9): weight shape of landmarks ahead")
    gamma_b: float = Field(default=0.9889, gt=0, description="eq. (9): weight shape of landmarks around")
    gamma_r: float = Field(default=0.5725, gt=0, le=1, description="eqs. (10)-(11): highest look bid")
    ahead_half_angle_deg: float = Field(default=45.0, gt=0, le=180, description="set A: within this of the motion")
    dwell_s: float = Field(default=0.8, gt=0, description="hold a random look direction this long")
    tilt_deg: float = Field(default=8.0, ge=-90, le=90)
    fresh_s: float = Field(default=1.0, gt=0, description="a known location older than this does not count")
    bid_ttl: float = Field(default=0.5, gt=0, le=10)


class RiskManager(Service):
    name = "risk_manager"
    inputs = ("visual_memory/sightings", "map_manager/locations", "vision/sightings", "coordinator/decision",
              "map_manager/reply")
    outputs = ("map_request", "nav_bid")
    period = 0.1
    Params = RiskManagerParams

    def __init__(self, params=None) -> None:
        super().__init__(params)
        # the latest location of each landmark, from any stream
        self.known = Landmarks(dict.fromkeys(("vision", "memory", "map"), "fresh_s"), params=self.p, hold_s=0.0)
        self.motion_dir = 0.0
        self.q = {"ahead": 0.0, "around": 0.0}
        self.req = {"ahead": 0, "around": 0}  # id of the newest answer taken, per set
        self.asked: dict[int, str] = {}  # request id -> set, until answered
        self.req_id = 0
        self.look: Look | None = None
        self.look_kind = ""
        self.look_until = -1.0
        self.risk = 1.0
        self.bids = 0

    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, Sightings):
            self.known.take(ctx.now, topic, msg.sightings)
        elif isinstance(msg, Decision) and msg.resource == "motion" and msg.action is not None:
            if msg.action.kind == "move":
                self.motion_dir = msg.action.direction
        elif isinstance(msg, MapReply) and msg.requester == ctx.name and msg.kind == "quality":
            which = self.asked.pop(msg.request_id, None)
            if which is not None and msg.request_id > self.req[which]:
                self.req[which] = msg.request_id  # the newest answer for this set
                self.q[which] = msg.quality or 0.0
            for rid in [r for r in self.asked if r < msg.request_id - 50]:
                del self.asked[rid]

    def sets(self, now: float) -> tuple[list[int], list[int]]:
        half = math.radians(self.p.ahead_half_angle_deg)
        ahead, around = [], []
        for code, lm in sorted(self.known.view(now).items()):
            (ahead if abs(wrap_atan2(lm.bearing - self.motion_dir)) <= half else around).append(code)
        return ahead, around

    def on_tick(self, ctx: Context) -> None:
        ahead, around = self.sets(ctx.now)
        for which, codes in (("ahead", ahead), ("around", around)):
            if len(codes) >= 3:
                self.req_id += 1
                self.asked[self.req_id] = which
                ctx.publish("map_request", MapRequest, request_id=self.req_id, kind="quality", codes=tuple(codes))
            else:
                self.q[which] = 0.0
        r = self.risk = risk(len(ahead), len(around), self.q["ahead"], self.q["around"], self.p.gamma_a,
                             self.p.gamma_b)
        if len(ahead) < 6:
            kind, value = "ahead", self.p.gamma_r * r
        elif len(around) < 6:
            kind, value = "around", self.p.gamma_r * r * r
        else:
            return
        if self.look is None or ctx.now >= self.look_until or kind != self.look_kind:
            if kind == "ahead":
                pan = float(ctx.rng.uniform(-math.pi / 4, math.pi / 4))
            else:
                pan = wrap_atan2(float(ctx.rng.uniform(math.pi / 4, 7 * math.pi / 4)))
            pan = clip_pan(pan)
            self.look = Look(pan=pan, tilt=math.radians(self.p.tilt_deg))
            self.look_kind = kind
            self.look_until = ctx.now + self.p.dwell_s
        if value > 0.0:
            ctx.publish("nav_bid", Bid, bidder=ctx.name, resource="camera", action=self.look, value=value,
                        ttl=self.p.bid_ttl)
            self.bids += 1

    def status_extra(self) -> dict[str, int]:
        return {"bids": self.bids}
