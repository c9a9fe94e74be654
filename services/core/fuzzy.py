"""Fuzzy numbers as alpha-cuts at fixed levels (paper section 3.2.1).

A :class:`Fuzzy` holds two numpy arrays, the lower and upper bounds of its
alpha-cuts at :data:`schemas.fuzzy.ALPHA_LEVELS`; every operation is one
vectorised numpy expression over all levels.  Interval arithmetic is exactly
the paper's; the trigonometric and polar conversions give the exact range of
the function over each cut (so they are outer bounds that are also tight).

Angles are :class:`Fuzzy` numbers in radians kept "short": lo and hi are
unwrapped so that hi - lo is the true width of the cut (never more than
2*pi) and the core's midpoint lies in (-pi, pi].  A heading interval that
crosses +-pi is therefore e.g. [3.0, 3.3], not [-3.0, 3.0].
"""
from __future__ import annotations

import math
from typing import Union

import numpy as np

from schemas.fuzzy import ALPHA_LEVELS, FuzzyMsg

LEVELS = np.asarray(ALPHA_LEVELS, dtype=float)
NL = len(LEVELS)
_LEVEL_INDEX = {float(a): i for i, a in enumerate(ALPHA_LEVELS)}
TWO_PI = 2.0 * math.pi

Number = Union[float, int, "Fuzzy"]


class FuzzyError(ValueError):
    """An operation undefined on the given fuzzy operands (e.g. 0 in a divisor)."""


def wrap_angle(a: float) -> float:
    """Wrap an angle to (-pi, pi]."""
    a = math.fmod(a + math.pi, TWO_PI)
    if a <= 0.0:
        a += TWO_PI
    return a - math.pi


def wrap_atan2(a: float) -> float:
    """Wrap an angle to [-pi, pi] as ``atan2(sin a, cos a)``.

    Not :func:`wrap_angle`: the two differ in the last bits (and this one
    gives -pi as well as pi), so each caller keeps the one it was written with."""
    return math.atan2(math.sin(a), math.cos(a))


def mid(f) -> float:
    """Midpoint of the core of a :class:`Fuzzy` or of a
    :class:`~schemas.fuzzy.FuzzyMsg` (anything with ``lo`` and ``hi`` cuts):
    the crisp value the number stands for."""
    return 0.5 * float(f.lo[-1] + f.hi[-1])


class Fuzzy:
    __slots__ = ("lo", "hi")

    def __init__(self, lo, hi, check: bool = True):
        lo = np.asarray(lo, dtype=float)
        hi = np.asarray(hi, dtype=float)
        if check:
            if lo.shape != (NL,) or hi.shape != (NL,):
                raise FuzzyError(f"a fuzzy number needs {NL} alpha-cuts, got {lo.shape}, {hi.shape}")
            if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
                raise FuzzyError("alpha-cut bounds must be finite")
            if np.any(lo > hi + 1e-9) or np.any(np.diff(lo) < -1e-9) or np.any(np.diff(hi) > 1e-9):
                raise FuzzyError(f"alpha-cuts are not nested: lo={lo}, hi={hi}")
        self.lo = lo
        self.hi = hi

    # ----------------------------------------------------------- constructors
    @classmethod
    def crisp(cls, x: float) -> "Fuzzy":
        v = np.full(NL, float(x))
        return cls(v, v.copy(), check=False)

    @classmethod
    def triangular(cls, a: float, m: float, b: float) -> "Fuzzy":
        """Triangular number with support [a, b] and core m."""
        if not a <= m <= b:
            raise FuzzyError(f"triangular needs a <= m <= b, got {a}, {m}, {b}")
        return cls(a + (m - a) * LEVELS, b - (b - m) * LEVELS, check=False)

    @classmethod
    def trapezoidal(cls, a: float, b: float, c: float, d: float) -> "Fuzzy":
        if not a <= b <= c <= d:
            raise FuzzyError(f"trapezoidal needs a <= b <= c <= d, got {a}, {b}, {c}, {d}")
        return cls(a + (b - a) * LEVELS, d - (d - c) * LEVELS, check=False)

    @classmethod
    def around(cls, m: float, spread: float) -> "Fuzzy":
        """Symmetric triangular number m +- spread (support half-width)."""
        s = abs(float(spread))
        return cls.triangular(m - s, m, m + s)

    @classmethod
    def from_msg(cls, msg: FuzzyMsg) -> "Fuzzy":
        # a FuzzyMsg is validated when it is built (six cuts, finite, nested
        # within the same 1e-9 as the check here): no second check
        return cls(np.array(msg.lo, dtype=float), np.array(msg.hi, dtype=float), check=False)

    def to_msg(self) -> FuzzyMsg:
        lo, hi = tuple(self.lo.tolist()), tuple(self.hi.tolist())
        if len(lo) == NL and len(hi) == NL:
            # FuzzyMsg's own check (finite, nested) runs where the message
            # that carries it is built - pydantic runs a model's "after"
            # validator on instances too - so it is not run twice
            return FuzzyMsg.model_construct(lo=lo, hi=hi)
        return FuzzyMsg(lo=lo, hi=hi)

    # -------------------------------------------------------------- accessors
    def cut(self, alpha: float) -> tuple[float, float]:
        """The alpha-cut, interpolating linearly between the fixed levels."""
        i = _LEVEL_INDEX.get(alpha)
        if i is not None:            # a fixed level: np.interp gives exactly the stored cut
            return float(self.lo[i]), float(self.hi[i])
        if not 0.0 <= alpha <= 1.0:
            raise FuzzyError(f"alpha must be in [0, 1], got {alpha}")
        return float(np.interp(alpha, LEVELS, self.lo)), float(np.interp(alpha, LEVELS, self.hi))

    def width(self, alpha: float = 0.0) -> float:
        lo, hi = self.cut(alpha)
        return hi - lo

    @property
    def support(self) -> tuple[float, float]:
        return float(self.lo[0]), float(self.hi[0])

    @property
    def core(self) -> tuple[float, float]:
        return float(self.lo[-1]), float(self.hi[-1])

    @property
    def mid(self) -> float:
        """Midpoint of the core: the crisp value the number stands for (:func:`mid`, inlined: a hot path)."""
        return 0.5 * float(self.lo[-1] + self.hi[-1])

    def contains(self, x: float, alpha: float = 0.0) -> bool:
        lo, hi = self.cut(alpha)
        return lo - 1e-12 <= x <= hi + 1e-12

    # ------------------------------------------------------------- arithmetic
    @staticmethod
    def _lift(x: Number) -> "Fuzzy":
        return x if isinstance(x, Fuzzy) else Fuzzy.crisp(float(x))

    def __add__(self, o: Number) -> "Fuzzy":
        o = self._lift(o)
        return Fuzzy(self.lo + o.lo, self.hi + o.hi, check=False)

    __radd__ = __add__

    def __sub__(self, o: Number) -> "Fuzzy":
        o = self._lift(o)
        return Fuzzy(self.lo - o.hi, self.hi - o.lo, check=False)

    def __rsub__(self, o: Number) -> "Fuzzy":
        return self._lift(o) - self

    def __neg__(self) -> "Fuzzy":
        return Fuzzy(-self.hi, -self.lo, check=False)

    def __mul__(self, o: Number) -> "Fuzzy":
        if not isinstance(o, Fuzzy):
            k = float(o)
            return Fuzzy(self.lo * k, self.hi * k, check=False) if k >= 0 else Fuzzy(self.hi * k, self.lo * k, check=False)
        p = np.stack([self.lo * o.lo, self.lo * o.hi, self.hi * o.lo, self.hi * o.hi])
        return Fuzzy(p.min(axis=0), p.max(axis=0), check=False)

    __rmul__ = __mul__

    def reciprocal(self) -> "Fuzzy":
        if self.lo[0] <= 0.0 <= self.hi[0]:
            raise FuzzyError(f"division by a fuzzy number whose support {self.support} holds 0")
        return Fuzzy(1.0 / self.hi, 1.0 / self.lo, check=False)

    def __truediv__(self, o: Number) -> "Fuzzy":
        return self * self._lift(o).reciprocal()

    def __rtruediv__(self, o: Number) -> "Fuzzy":
        return self._lift(o) * self.reciprocal()

    def widen(self, d: float) -> "Fuzzy":
        """Add d to both sides of every cut below the core (d >= 0)."""
        grow = d * (1.0 - LEVELS)
        return Fuzzy(self.lo - grow, self.hi + grow, check=False)

    def hull(self, o: "Fuzzy") -> "Fuzzy":
        return Fuzzy(np.minimum(self.lo, o.lo), np.maximum(self.hi, o.hi), check=False)

    def shift(self, d: float) -> "Fuzzy":
        return Fuzzy(self.lo + d, self.hi + d, check=False)

    def __repr__(self) -> str:
        return f"Fuzzy(support=[{self.lo[0]:.4g}, {self.hi[0]:.4g}], core=[{self.lo[-1]:.4g}, {self.hi[-1]:.4g}])"


# ------------------------------------------------------------------ angles
def normalize_angle(a: Fuzzy) -> Fuzzy:
    """Shift a fuzzy angle by 2*pi*k so that its core midpoint is in (-pi, pi]."""
    m = a.mid
    k = wrap_angle(m) - m
    lo, hi = a.lo + k, a.hi + k
    # a cut wider than a full turn is the full circle around the core
    w = hi - lo
    full = w > TWO_PI
    if np.any(full):
        c = wrap_angle(m)
        lo = np.where(full, c - math.pi, lo)
        hi = np.where(full, c + math.pi, hi)
    return Fuzzy(lo, hi, check=False)


def angle_width(a: Fuzzy, alpha: float = 0.7) -> float:
    """Width of the alpha-cut of a fuzzy angle, at most 2*pi."""
    return min(TWO_PI, a.width(alpha))


def _interval_cos(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact range of cos over each interval [lo, hi] (vectorised)."""
    clo = np.minimum(np.cos(lo), np.cos(hi))
    chi = np.maximum(np.cos(lo), np.cos(hi))
    # does [lo, hi] contain 2*pi*k (max 1) or pi + 2*pi*k (min -1)?
    has_max = np.floor(hi / TWO_PI) >= np.ceil(lo / TWO_PI)
    has_min = np.floor((hi - math.pi) / TWO_PI) >= np.ceil((lo - math.pi) / TWO_PI)
    chi = np.where(has_max, 1.0, chi)
    clo = np.where(has_min, -1.0, clo)
    return clo, chi


def fcos(a: Fuzzy) -> Fuzzy:
    lo, hi = _interval_cos(a.lo, a.hi)
    return Fuzzy(lo, hi, check=False)


def fsin(a: Fuzzy) -> Fuzzy:
    lo, hi = _interval_cos(a.lo - math.pi / 2, a.hi - math.pi / 2)
    return Fuzzy(lo, hi, check=False)


def polar_to_cartesian(r: Fuzzy, phi: Fuzzy) -> tuple[Fuzzy, Fuzzy]:
    """Exact range of (r cos phi, r sin phi) per cut (r must be >= 0)."""
    if r.lo[0] < 0:
        r = Fuzzy(np.maximum(r.lo, 0.0), np.maximum(r.hi, 0.0), check=False)
    return r * fcos(phi), r * fsin(phi)


def cartesian_to_polar(x: Fuzzy, y: Fuzzy) -> tuple[Fuzzy, Fuzzy]:
    """Exact range of (hypot(x, y), atan2(y, x)) over each cut's box.

    A box that holds the origin has the full circle as its heading."""
    xl, xh, yl, yh = x.lo, x.hi, y.lo, y.hi
    # distance: nearest point of the box to the origin, farthest corner
    nx = np.clip(0.0, xl, xh)
    ny = np.clip(0.0, yl, yh)
    rmin = np.hypot(nx, ny)
    rmax = np.hypot(np.maximum(np.abs(xl), np.abs(xh)), np.maximum(np.abs(yl), np.abs(yh)))
    # heading: the corners' angles unwrapped around the centre direction
    c = math.atan2(y.mid, x.mid)
    corners = np.stack([np.arctan2(yl, xl), np.arctan2(yl, xh), np.arctan2(yh, xl), np.arctan2(yh, xh)])
    rel = np.mod(corners - c + math.pi, TWO_PI) - math.pi
    plo = c + rel.min(axis=0)
    phi_hi = c + rel.max(axis=0)
    inside = (xl <= 0.0) & (xh >= 0.0) & (yl <= 0.0) & (yh >= 0.0)
    # a box straddling the negative half-axis relative to c but not the origin
    # is still handled by the corner rule because the box is convex and does
    # not contain the origin: its angular extent is below pi.
    plo = np.where(inside, c - math.pi, plo)
    phi_hi = np.where(inside, c + math.pi, phi_hi)
    # keep cuts nested (numerical safety)
    plo = np.maximum.accumulate(plo)
    phi_hi = np.minimum.accumulate(phi_hi)
    return Fuzzy(rmin, rmax, check=False), normalize_angle(Fuzzy(plo, phi_hi, check=False))


def imprecision(distance: Fuzzy, heading: Fuzzy, lam: float = 0.2, beta: float = 1.0, alpha: float = 0.7) -> float:
    """Imprecision of a location, paper equation (3)."""
    i_d = distance.width(alpha)
    i_h = angle_width(heading, alpha)
    return lam * math.tanh(beta * i_d) + (1.0 - lam) * i_h / TWO_PI
