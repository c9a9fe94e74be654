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

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import BumperContact, LandmarkSighting, ObstaclePoint, Obstacles, Odometry, Sightings
from services.core.fuzzy import LEVELS, Fuzzy, imprecision, normalize_angle, wrap_atan2
from services.core.robot import half_side, label_scales_field
from services.runtime.service import Context, Service


def _dev(f: Fuzzy) -> np.ndarray:
    """Half-width of each cut about the core's midpoint."""
    m = f.mid
    return np.maximum(m - f.lo, f.hi - m)


class Item:
    __slots__ = ("x", "y", "dd", "dh", "err", "height")

    def __init__(self, x: float, y: float, dd: Fuzzy, dh: Fuzzy, height: float | None = None) -> None:
        self.x, self.y = x, y          # crisp egocentric centre
        self.dd, self.dh = dd, dh      # distance / heading shape about 0
        self.err = np.zeros(len(LEVELS))  # position error radius per alpha level
        self.height = height           # label centre above the camera, from the sighting's elevation

    @classmethod
    def from_polar(cls, d: Fuzzy, h: Fuzzy, elevation: float | None = None) -> "Item":
        r, th = d.mid, h.mid
        height = None if elevation is None else r * math.tan(elevation)
        return cls(r * math.cos(th), r * math.sin(th), d.shift(-r), h.shift(-th), height)

    def elevation(self) -> float | None:
        if self.height is None:
            return None
        return math.atan2(self.height, max(0.05, math.hypot(self.x, self.y)))

    def move(self, dx: Fuzzy, dy: Fuzzy, dyaw: Fuzzy) -> None:
        r = math.hypot(self.x, self.y)
        px, py = self.x - dx.mid, self.y - dy.mid
        c, s = math.cos(-dyaw.mid), math.sin(-dyaw.mid)
        self.x, self.y = c * px - s * py, s * px + c * py
        self.err = self.err + _dev(dx) + _dev(dy) + (r + 1e-9) * _dev(dyaw)

    def polar(self) -> tuple[Fuzzy, Fuzzy]:
        r = max(1e-6, math.hypot(self.x, self.y))
        th = math.atan2(self.y, self.x)
        e = self.err
        d = Fuzzy(np.maximum(0.0, r + self.dd.lo - e), r + self.dd.hi + e, check=False)
        ang = np.where(e >= r, math.pi, np.arcsin(np.clip(e / r, 0.0, 1.0)))
        h = normalize_angle(Fuzzy(th + self.dh.lo - ang, th + self.dh.hi + ang, check=False))
        return d, h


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
            it.err = _dev(sp)
            self.obstacles.append(it)
            del self.obstacles[: max(0, len(self.obstacles) - self.p.max_obstacles)]

    def half_side(self, code: int) -> float:
        return half_side(code, self.p.label_scales)

    def fuse_bump(self, bx: float, by: float) -> int | None:
        """Locate the one landmark whose box the bump can be on (see the module doc)."""
        rb, tb = math.hypot(bx, by), math.atan2(by, bx)
        fits = []
        for code, it in self.landmarks.items():
            d, h = it.polar()
            half = self.half_side(code)
            dl, dh_ = d.cut(self.p.bump_alpha)
            hl, hh = h.cut(self.p.bump_alpha)
            widen = math.asin(min(1.0, half * math.sqrt(2) / max(rb, 1e-6)))
            off = wrap_atan2(tb - h.mid)
            # how far the contact is from where this box's face is believed to be
            gap = max(0.0, math.hypot(it.x - bx, it.y - by) - half * math.sqrt(2))
            # and the centre the bump implies (behind the face, along the ray) must
            # itself be where the box can be: a bump on a wall that starts next to
            # the box would otherwise drag the box onto the wall
            rc = rb + half
            centre_ok = dl - 0.05 <= rc <= dh_ + 0.05 and hl - h.mid - 0.05 <= off <= hh - h.mid + 0.05
            if (dl - half * 1.5 - 0.05 <= rb <= dh_ and hl - h.mid - widen <= off <= hh - h.mid + widen
                    and gap <= self.p.bump_gap + min(0.25, 0.5 * (dh_ - dl)) and centre_ok):
                fits.append((gap, code))
        fits.sort()
        # exactly one landmark must explain the contact: the best, and clearly better than the next
        if not fits or (len(fits) > 1 and fits[1][0] - fits[0][0] < self.p.bump_margin):
            return None
        fits = [fits[0][1]]
        code = fits[0]
        half = self.half_side(code)
        r = rb + half  # the centre lies behind the face, along the ray through the contact
        it = Item(r * math.cos(tb), r * math.sin(tb), Fuzzy.around(0.0, 0.03), Fuzzy.crisp(0.0),
                  self.landmarks[code].height)
        it.err = (0.5 * half + 0.03) * (1.0 - LEVELS) + 0.01  # the box's unknown orientation
        self.landmarks[code] = it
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
