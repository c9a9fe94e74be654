"""The Visual Memory (paper section 4.2.1): a short-term memory of what was seen.

It stores landmarks and bumped obstacles at fuzzy egocentric locations,
moves them by every fuzzy odometry update, sharpens a landmark when Vision
sees it again, and forgets one whose imprecision (equation 3) passes a
threshold.  Its sightings reach the other systems like Vision's, but less
precise.

Representation: each item keeps its crisp egocentric centre, the fuzzy
shape of its last sighting (distance and heading offsets about their
cores, as Vision reported them) and an accumulated position-error radius
per alpha level.  An odometry step moves the centre by the step's core and
adds the step's spread to the radius: the translation spread, plus the
heading spread times the item's distance - which is why the imprecision
grows faster when the robot turns.  The reported distance and heading are
the sighting's shape widened by that radius, an outer bound that does not
suffer the wrapping effect of re-boxing a rotated interval every step.

Beyond the paper, a bump can sharpen a landmark: when the bumper touches
something where a remembered landmark's box can be (inside its fuzzy
location, dilated by half the box), and only one landmark fits, the contact
point is taken as a point of that box's face.  Close to a landmark the
camera can no longer frame its label, so without this the robot arriving at
an unseen target would have only ever more imprecise odometry to go on.
"""
from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import BumperContact, LandmarkSighting, ObstaclePoint, Obstacles, Odometry, Sightings
from services.core.fuzzy import Fuzzy, imprecision
from services.core.robot import half_side, label_scales_field
from services.runtime.service import Context, Service

from .items import Item, bump_fit, deviation, item_on_face


class VisualMemoryParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    forget_imprecision: float = Field(default=0.45, gt=0, le=1, description="forget a landmark above this eq. (3) value")
    obstacle_forget_err: float = Field(default=2.0, gt=0, description="forget an obstacle whose error radius (support) passes this, m")
    obstacle_spread: float = Field(default=0.05, ge=0, description="initial spread of a bumped point, m")
    max_obstacles: int = Field(default=200, ge=1)
    obstacle_merge: float = Field(default=0.08, ge=0, description="a bump this close to a remembered one is the same")
    bump_margin: float = Field(default=0.4, ge=0, description="the next landmark must be this much farther from a bump")
    bump_alpha: float = Field(default=0.5, ge=0, le=1, description="the bump must lie in this alpha-cut of the location")
    bump_gap: float = Field(default=0.2, ge=0, description="... and this close to the believed face (plus half the cut, up to 0.25 m)")
    bump_fusion: bool = Field(default=True, description="a bump where exactly one landmark's box can be locates it")
    label_scales: dict[str, float] = label_scales_field()


class VisualMemory(Service):
    name = "visual_memory"
    inputs = ("vision/sightings", "base/odom", "base/bumper")
    outputs = ("sightings", "obstacles")
    period = 0.1
    Params = VisualMemoryParams

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self.landmarks: dict[int, Item] = {}
        self.obstacles: list[Item] = []
        self.forgotten = 0
        self.fused = 0

    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, Odometry):
            dx, dy, dyaw = Fuzzy.from_msg(msg.dx), Fuzzy.from_msg(msg.dy), Fuzzy.from_msg(msg.dyaw)
            for it in self.landmarks.values():
                it.move(dx, dy, dyaw)
            for it in self.obstacles:
                it.move(dx, dy, dyaw)
        elif isinstance(msg, Sightings):
            for s in msg.sightings:
                self.landmarks[s.code] = Item.from_polar(Fuzzy.from_msg(s.distance), Fuzzy.from_msg(s.heading),
                                                         s.elevation)
        elif isinstance(msg, BumperContact):
            if self.p.bump_fusion:
                self.fuse_bump(msg.x, msg.y)
            if any(math.hypot(o.x - msg.x, o.y - msg.y) < self.p.obstacle_merge for o in self.obstacles):
                return  # the same contact again (the bumper stays pressed)
            sp = Fuzzy.around(0.0, self.p.obstacle_spread)
            it = Item(msg.x, msg.y, sp, Fuzzy.crisp(0.0))
            it.err = deviation(sp)
            self.obstacles.append(it)
            del self.obstacles[: max(0, len(self.obstacles) - self.p.max_obstacles)]

    def half_side(self, code: int) -> float:
        return half_side(code, self.p.label_scales)

    def fuse_bump(self, bx: float, by: float) -> int | None:
        """Locate the one landmark whose box the bump can be on (see the module doc)."""
        code = bump_fit(self.landmarks, bx, by, self.half_side, self.p.bump_alpha, self.p.bump_gap,
                        self.p.bump_margin)
        if code is None:
            return None
        self.landmarks[code] = item_on_face(bx, by, self.half_side(code), self.landmarks[code].height)
        self.fused += 1
        return code

    def on_tick(self, ctx: Context) -> None:
        out = []
        for code in sorted(self.landmarks):
            d, h = self.landmarks[code].polar()
            imp = imprecision(d, h)
            if imp > self.p.forget_imprecision:
                del self.landmarks[code]
                self.forgotten += 1
                continue
            out.append(LandmarkSighting(code=code, distance=d.to_msg(), heading=h.to_msg(), source="memory",
                                        imprecision=min(1.0, imp), elevation=self.landmarks[code].elevation()))
        ctx.publish("sightings", Sightings, sightings=tuple(out))
        self.obstacles = [o for o in self.obstacles if o.err[0] <= self.p.obstacle_forget_err]
        # published even when empty: a subscriber must learn that the last bump was forgotten
        pts = tuple(ObstaclePoint(x=Fuzzy.around(o.x, o.err[0]).to_msg(), y=Fuzzy.around(o.y, o.err[0]).to_msg())
                    for o in self.obstacles)
        ctx.publish("obstacles", Obstacles, points=pts)

    def status_extra(self) -> dict[str, int]:
        return {"forgotten": self.forgotten, "fused": self.fused}
