"""The Visual Memory's items and bump geometry (pure: no transport).

An :class:`Item` is a remembered landmark or bumped point: its crisp
egocentric centre, the fuzzy shape of its last sighting about its cores, and
an accumulated position-error radius per alpha level (see the service's
module doc).  :func:`bump_fit` finds the one landmark whose box a bump can
be on, and :func:`item_on_face` is that landmark located from the bump.
"""
from __future__ import annotations

import math
from typing import Callable, Mapping

import numpy as np

from services.core.fuzzy import LEVELS, Fuzzy, normalize_angle, wrap_atan2


def deviation(f: Fuzzy) -> np.ndarray:
    """Half-width of each cut about the core's midpoint."""
    m = f.mid
    return np.maximum(m - f.lo, f.hi - m)


class Item:
    __slots__ = ("x", "y", "dd", "dh", "err", "height", "anchor", "ox", "oy", "oerr", "var", "normal")

    def __init__(self, x: float, y: float, dd: Fuzzy, dh: Fuzzy, height: float | None = None) -> None:
        self.x, self.y = x, y          # crisp egocentric centre
        self.dd, self.dh = dd, dh      # distance / heading shape about 0
        self.err = np.zeros(len(LEVELS))  # position error radius per alpha level
        self.height = height           # label centre above the camera, from the sighting's elevation
        # a bump anchored to a landmark (see :meth:`anchor_to`): its code, the
        # offset from the landmark's centre in the robot's frame, and that
        # offset's error radius per alpha level
        self.anchor: int | None = None
        self.ox = self.oy = 0.0
        self.oerr = self.err
        self.var = None  # independent steps: the variance-like sum of the step spreads since err was set
        self.normal: float | None = None  # a bump: the egocentric heading from the robot to it when it was made

    @classmethod
    def from_polar(cls, d: Fuzzy, h: Fuzzy, elevation: float | None = None) -> "Item":
        r, th = d.mid, h.mid
        height = None if elevation is None else r * math.tan(elevation)
        return cls(r * math.cos(th), r * math.sin(th), d.shift(-r), h.shift(-th), height)

    def elevation(self) -> float | None:
        if self.height is None:
            return None
        return math.atan2(self.height, max(0.05, math.hypot(self.x, self.y)))

    def move(self, dx: Fuzzy, dy: Fuzzy, dyaw: Fuzzy, independent: bool = False) -> None:
        r = math.hypot(self.x, self.y)
        px, py = self.x - dx.mid, self.y - dy.mid
        c, s = math.cos(-dyaw.mid), math.sin(-dyaw.mid)
        self.x, self.y = c * px - s * py, s * px + c * py
        if self.normal is not None:
            self.normal = math.atan2(math.sin(self.normal - dyaw.mid), math.cos(self.normal - dyaw.mid))
        sx, sy, syaw = deviation(dx), deviation(dy), (r + 1e-9) * deviation(dyaw)
        if independent:
            # the steps' errors independent: their spreads add in quadrature
            step = sx + sy + syaw
            var = step * step if self.var is None else self.var + step * step
            self.err = self.err + np.sqrt(var) - (0.0 if self.var is None else np.sqrt(self.var))
            self.var = var
        else:  # the paper's fuzzy sum, added in the order it always was
            self.err = self.err + sx + sy + syaw
        if self.anchor is not None:
            # the offset from the landmark only turns with the robot
            ox, oy = self.ox, self.oy
            self.ox, self.oy = c * ox - s * oy, s * ox + c * oy
            self.oerr = self.oerr + (math.hypot(ox, oy) + 1e-9) * deviation(dyaw)

    def spread(self) -> np.ndarray:
        """The position error radius per alpha level: the sighting's distance
        and heading spreads (the latter at the item's range) plus ``err``."""
        r = math.hypot(self.x, self.y)
        return deviation(self.dd) + r * deviation(self.dh) + self.err

    def anchor_to(self, code: int, lm: "Item") -> None:
        """Remember this (bumped) item relative to the landmark ``lm``: the
        offset's error is both positions' errors now."""
        self.anchor = code
        self.ox, self.oy = self.x - lm.x, self.y - lm.y
        self.oerr = self.err + lm.spread()

    def relocate(self, lm: "Item") -> bool:
        """Place an anchored item from a new sighting of its landmark, when
        that is more precise than where odometry has carried it."""
        err = lm.spread() + self.oerr
        if err[0] >= self.err[0]:
            return False
        self.x, self.y, self.err, self.var = lm.x + self.ox, lm.y + self.oy, err, None
        return True

    def polar(self) -> tuple[Fuzzy, Fuzzy]:
        r = max(1e-6, math.hypot(self.x, self.y))
        th = math.atan2(self.y, self.x)
        e = self.err
        d = Fuzzy(np.maximum(0.0, r + self.dd.lo - e), r + self.dd.hi + e, check=False)
        ang = np.where(e >= r, math.pi, np.arcsin(np.clip(e / r, 0.0, 1.0)))
        h = normalize_angle(Fuzzy(th + self.dh.lo - ang, th + self.dh.hi + ang, check=False))
        return d, h


def bump_fit(landmarks: Mapping[int, Item], bx: float, by: float, half_of: Callable[[int], float], alpha: float,
             gap_tol: float, margin: float) -> int | None:
    """The one landmark whose box the bump at (bx, by) can be on: inside its
    location's ``alpha`` cut dilated by half the box, within ``gap_tol`` (plus
    half the cut, up to 0.25 m) of its believed face, and ``margin`` nearer
    than the next such landmark; None if there is not exactly one."""
    rb, tb = math.hypot(bx, by), math.atan2(by, bx)
    fits = []
    for code, it in landmarks.items():
        d, h = it.polar()
        half = half_of(code)
        dl, dh_ = d.cut(alpha)
        hl, hh = h.cut(alpha)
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
                and gap <= gap_tol + min(0.25, 0.5 * (dh_ - dl)) and centre_ok):
            fits.append((gap, code))
    fits.sort()
    # exactly one landmark must explain the contact: the best, and clearly better than the next
    if not fits or (len(fits) > 1 and fits[1][0] - fits[0][0] < margin):
        return None
    return fits[0][1]


def item_on_face(bx: float, by: float, half: float, height: float | None) -> Item:
    """A landmark located by a bump at (bx, by) on its box (half side ``half``)."""
    rb, tb = math.hypot(bx, by), math.atan2(by, bx)
    r = rb + half  # the centre lies behind the face, along the ray through the contact
    it = Item(r * math.cos(tb), r * math.sin(tb), Fuzzy.around(0.0, 0.03), Fuzzy.crisp(0.0), height)
    it.err = (0.5 * half + 0.03) * (1.0 - LEVELS) + 0.01  # the box's unknown orientation
    return it
