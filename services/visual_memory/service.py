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
grows the radius by the step's spread: the translation spread, plus the
heading spread times the item's distance - which is why the imprecision
grows faster when the robot turns.  The paper's fuzzy sum adds the steps'
spreads (``odometry_steps: add``), as if every step erred the same way;
by default (``independent``, beyond the paper) they add in quadrature, as
the independent step errors of the simulated base do, so that what was
seen or bumped is remembered for the tens of seconds a way round takes.
The reported distance and heading are the sighting's shape widened by
that radius, an outer bound that does not suffer the wrapping effect of
re-boxing a rotated interval every step.

Beyond the paper, a bump can sharpen a landmark: when the bumper touches
something where a remembered landmark's box can be (inside its fuzzy
location, dilated by half the box), and only one landmark fits, the contact
point is taken as a point of that box's face.  Close to a landmark the
camera can no longer frame its label, so without this the robot arriving at
an unseen target would have only ever more imprecise odometry to go on.

Also beyond the paper (``anchor_reach`` > 0): a bump near a located
landmark's box is remembered relative to it as well, the offset from the
landmark's centre turned by odometry's heading only (its error grows by
the offset's length times the heading spread, not by the robot's range).
Each Vision sighting of that landmark places the bump again from the new
sighting when that is more precise than where odometry carried it, and a
bump that odometry made too imprecise to publish waits, unpublished, for
its landmark while the offset's error stays below ``anchor_keep_err``.  A
room's wall beside a landmark is so remembered as long as the landmark is
seen, not for the ten seconds or so odometry's spreads allow.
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
    anchor_reach: float = Field(default=0.0, ge=0, description="beyond the paper: a bump this near a located landmark's "
                                "box is also remembered relative to it, and placed again from its sightings; 0: off, m")
    anchor_max_err: float = Field(default=0.5, gt=0, description="... a landmark located within this error radius, m")
    anchor_keep_err: float = Field(default=1.0, ge=0, description="an anchored bump that odometry made too imprecise "
                                   "waits, unpublished, for its landmark while its offset's error is below this, m")
    odometry_steps: str = Field(default="independent", pattern="^(add|independent)$",
                                description="how the spreads of successive odometry steps accumulate in a "
                                "remembered item's error: independent (beyond the paper: in quadrature, as "
                                "independent errors do; the simulated base's are) or add (the paper's fuzzy sum, a "
                                "worst case: every step's error the same way; for a base whose errors are mostly "
                                "systematic, e.g. a wrong wheel diameter)")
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
            ind = self.p.odometry_steps == "independent"
            for it in self.landmarks.values():
                it.move(dx, dy, dyaw, ind)
            for it in self.obstacles:
                it.move(dx, dy, dyaw, ind)
        elif isinstance(msg, Sightings):
            for s in msg.sightings:
                lm = self.landmarks[s.code] = Item.from_polar(Fuzzy.from_msg(s.distance), Fuzzy.from_msg(s.heading),
                                                              s.elevation)
                if self.p.anchor_reach > 0:
                    self.anchor_bumps(s.code, lm)
        elif isinstance(msg, BumperContact):
            if self.p.bump_fusion:
                self.fuse_bump(msg.x, msg.y)
            if any(math.hypot(o.x - msg.x, o.y - msg.y) < self.p.obstacle_merge for o in self.obstacles):
                return  # the same contact again (the bumper stays pressed)
            sp = Fuzzy.around(0.0, self.p.obstacle_spread)
            it = Item(msg.x, msg.y, sp, Fuzzy.crisp(0.0))
            it.err = deviation(sp)
            it.normal = math.atan2(msg.y, msg.x)  # the obstacle lies beyond the contact, seen from the robot
            if self.p.anchor_reach > 0:
                near = min(((self.box_gap(c, lm, it), c) for c, lm in self.landmarks.items()
                            if self.can_anchor(c, lm, it)), default=None)
                if near is not None:
                    it.anchor_to(near[1], self.landmarks[near[1]])
            self.obstacles.append(it)
            del self.obstacles[: max(0, len(self.obstacles) - self.p.max_obstacles)]

    def half_side(self, code: int) -> float:
        return half_side(code, self.p.label_scales)

    def box_gap(self, code: int, lm: Item, it: Item) -> float:
        return math.hypot(lm.x - it.x, lm.y - it.y) - math.sqrt(2.0) * self.half_side(code)

    def can_anchor(self, code: int, lm: Item, it: Item) -> bool:
        return self.box_gap(code, lm, it) <= self.p.anchor_reach and lm.spread()[0] <= self.p.anchor_max_err

    def anchor_bumps(self, code: int, lm: Item) -> None:
        """A sighting of landmark ``code`` places the bumps anchored to it
        again (where that is more precise than odometry's), and anchors the
        bumps near it that have no landmark yet."""
        for o in self.obstacles:
            if o.anchor == code:
                o.relocate(lm)
            elif o.anchor is None and o.err[0] <= self.p.obstacle_forget_err and self.can_anchor(code, lm, o):
                o.anchor_to(code, lm)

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
        forget = self.p.obstacle_forget_err
        self.obstacles = [o for o in self.obstacles if o.err[0] <= forget
                          or (o.anchor is not None and o.oerr[0] <= self.p.anchor_keep_err)]
        # published even when empty: a subscriber must learn that the last bump was forgotten
        pts = tuple(ObstaclePoint(x=Fuzzy.around(o.x, o.err[0]).to_msg(), y=Fuzzy.around(o.y, o.err[0]).to_msg(),
                                  normal=o.normal)
                    for o in self.obstacles if o.err[0] <= forget)
        ctx.publish("obstacles", Obstacles, points=pts)

    def status_extra(self) -> dict[str, int]:
        return {"forgotten": self.forgotten, "fused": self.fused}
