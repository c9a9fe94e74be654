"""Fuzzy beta-coefficient network (paper sections 3.1 and 3.2.2).

A beta-unit ABC/D stores the beta-vector of equation (1),

    beta = X^-1 X_D,   X = [X_A X_B X_C],  X_i = (x_i, y_i, 1)^T,

i.e. the barycentric coordinates of D in the triangle ABC, and computes D
from the current locations of A, B and C by equation (2), X'_D = X' beta.

Locations are fuzzy egocentric polar coordinates (distance r, heading phi),
each a fuzzy number given by its alpha-cuts at :data:`LEVELS`.  In this
module a batch of fuzzy locations is a float array of shape ``(..., 4, NL)``
holding ``r_lo, r_hi, phi_lo, phi_hi`` per level ("loc arrays").

Tight outer alpha-cuts
----------------------
Evaluating (1) by Cramer's rule in the interval arithmetic of 3.2.1 is far
too wide (every coordinate appears several times, so the dependency problem
multiplies the widths) and most good configurations then hold 0 in the
determinant.  Instead, per alpha-cut, we bound the exact image of the input
boxes (the extension principle):

* **creation (eq. 1).**  Any projection <beta, d> is linear-fractional in
  each of the points A, B, C, D separately (numerator and denominator are
  affine in it), hence quasi-linear: over a product of convex sets its
  extremes are at products of extreme points.  So beta is evaluated exactly
  (barycentric formula) on the grid of each polar box's spanning points:
  its two inner corners and ``phi_samples`` points of its outer arc (the
  hull of an annular sector; the only error is the outer arc's bulge between
  samples).  The
  set of betas (a 2-D set, since beta_A + beta_B + beta_C = 1 exactly) is
  enclosed in a convex polygon: the intersection of ``K_BETA`` half-planes
  whose offsets are the samples' support function, widened by a safety margin
  ``margin`` (relative to the width in that direction) that covers the
  curvature between samples.  The margin was measured, not proven: see
  ``bench.run_bench`` (containment) and ``tests/unit/test_beta.py``.
  The determinant det X (twice the signed area of ABC) is bounded on the
  same grid with a rigorous margin (:func:`det_margin`); a configuration
  whose determinant range holds 0 cannot be inverted and is refused with
  the reason.
* **use (eq. 2).**  ``D' = sum_i beta_i P'_i`` with P'_i in the polar box
  (an annular sector) of landmark i and beta in the stored polygon.  Its
  support function in any direction d is computed *exactly*:
  ``h(d) = max_{beta in polygon} sum_i max(beta_i M_i(d), beta_i m_i(d))``
  where ``[m_i, M_i]`` is the exact range of ``<P'_i, d>`` over the sector
  (a convex function of beta, so the maximum is at a polygon vertex).  The
  intersection of the half-planes for ``K_OUT`` directions is an outer
  polygon of D'; its exact polar range (nearest/farthest point, angular
  extent) is the result.  This step is a rigorous outer bound given the
  stored polygon.

Propagation (section 3.1) is done in vectorised rounds; each object-unit
keeps the least imprecise estimate by equation (3).  Beta-units are never
removed.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Hashable, Iterable

import numpy as np

from services.core.fuzzy import LEVELS, NL, TWO_PI, Fuzzy

LEVEL_07 = int(np.argmin(np.abs(LEVELS - 0.7)))  # index of the 0.7 alpha-cut (eq. 3)

K_BETA = 8  # half-planes enclosing a beta alpha-cut
K_OUT = 12  # half-planes enclosing an estimate alpha-cut
K_SCREEN = 4  # half-planes of the propagation's screening pass (looser, so never optimistic)
DEFAULT_MARGIN = (0.01, 0.3)
DEFAULT_PHI_SAMPLES = 3
DEFAULT_SPLIT = 0.15  # subdivide the input box when min |det X| < this * max |det X|

_TB = TWO_PI * np.arange(K_BETA) / K_BETA
_DB = np.stack([np.cos(_TB), np.sin(_TB)], axis=1)  # (K_BETA, 2)
_KO = TWO_PI * np.arange(K_OUT) / K_OUT


# ----------------------------------------------------------------- helpers
def loc_from_fuzzy(r: Fuzzy, phi: Fuzzy) -> np.ndarray:
    """Pack a fuzzy polar location into a ``(4, NL)`` loc array."""
    return np.stack([r.lo, r.hi, phi.lo, phi.hi])


def loc_to_fuzzy(loc: np.ndarray) -> tuple[Fuzzy, Fuzzy]:
    """Unpack a ``(4, NL)`` loc array (headings are kept unwrapped)."""
    return Fuzzy(loc[0].copy(), loc[1].copy(), check=False), Fuzzy(loc[2].copy(), loc[3].copy(), check=False)


def imprecision_loc(loc: np.ndarray, lam: float = 0.2, beta: float = 1.0) -> np.ndarray:
    """Equation (3), vectorised over loc arrays ``(..., 4, NL)``.

    ``I = lam * tanh(beta * I_d) + (1 - lam) * I_h / (2 pi)`` with I_d, I_h the
    widths of the 0.7 alpha-cuts of distance and heading."""
    i_d = loc[..., 1, LEVEL_07] - loc[..., 0, LEVEL_07]
    i_h = np.minimum(loc[..., 3, LEVEL_07] - loc[..., 2, LEVEL_07], TWO_PI)
    return lam * np.tanh(beta * i_d) + (1.0 - lam) * i_h / TWO_PI


def loc_center_xy(loc: np.ndarray) -> np.ndarray:
    """Cartesian point of the core midpoints, ``(..., 2)``."""
    r = 0.5 * (loc[..., 0, -1] + loc[..., 1, -1])
    p = 0.5 * (loc[..., 2, -1] + loc[..., 3, -1])
    return np.stack([r * np.cos(p), r * np.sin(p)], axis=-1)


def _cross(ax, ay, bx, by):
    return ax * by - ay * bx


def barycentric(a, b, c, d):
    """Exact (Prescott) beta-vector of eq. (1) for crisp points ``(..., 2)``.

    Returns ``(beta (..., 3), det)`` where det = det X (twice the signed
    area of ABC).  ``X^-1 X_D`` is the vector of barycentric coordinates."""
    det = _cross(b[..., 0] - a[..., 0], b[..., 1] - a[..., 1], c[..., 0] - a[..., 0], c[..., 1] - a[..., 1])
    na = _cross(b[..., 0] - d[..., 0], b[..., 1] - d[..., 1], c[..., 0] - d[..., 0], c[..., 1] - d[..., 1])
    nb = _cross(c[..., 0] - d[..., 0], c[..., 1] - d[..., 1], a[..., 0] - d[..., 0], a[..., 1] - d[..., 1])
    ba, bb = na / det, nb / det
    return np.stack([ba, bb, 1.0 - ba - bb], axis=-1), det


def _interval_cos(lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact range of cos over [lo, hi] (vectorised, any shape)."""
    c1, c2 = np.cos(lo), np.cos(hi)
    clo, chi = np.minimum(c1, c2), np.maximum(c1, c2)
    has_max = np.floor(hi / TWO_PI) >= np.ceil(lo / TWO_PI)
    has_min = np.floor((hi - math.pi) / TWO_PI) >= np.ceil((lo - math.pi) / TWO_PI)
    return np.where(has_min, -1.0, clo), np.where(has_max, 1.0, chi)


def _interval_cos_diff(lo: np.ndarray, hi: np.ndarray, th: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact range of cos(phi - th) for phi in [lo, hi] (broadcast shapes).

    The end values come from the angle-difference formula (no trig on the
    broadcast shape); the interior extremes from where lo - th falls once
    wrapped to [-pi, pi)."""
    w = hi - lo
    cl, sl, chh, shh = np.cos(lo), np.sin(lo), np.cos(hi), np.sin(hi)
    ct, st = np.cos(th), np.sin(th)
    c1 = cl * ct + sl * st
    c2 = chh * ct + shh * st
    a = np.mod(lo - th + math.pi, TWO_PI) - math.pi  # [-pi, pi)
    b = a + w
    has_max = ((a <= 0.0) & (b >= 0.0)) | (b >= TWO_PI)
    has_min = (b >= math.pi) | (a <= -math.pi)
    return np.where(has_min, -1.0, np.minimum(c1, c2)), np.where(has_max, 1.0, np.maximum(c1, c2))


def _sector_samples(loc: np.ndarray, phi_samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample points of polar boxes ``(..., 4, L)`` -> x, y of shape (..., L, S).

    The points are the two inner corners and ``phi_samples`` points of the
    outer arc: the convex hull of an annular sector is the hull of its inner
    corners and its outer arc (the inner arc bulges inwards), so these points
    span it up to the outer arc's bulge between samples (see
    :func:`det_margin`).  S = 2 + phi_samples."""
    t = np.linspace(0.0, 1.0, max(phi_samples, 2))
    lo, hi = loc[..., 2, :, None], loc[..., 3, :, None]
    p = np.concatenate([lo, hi, lo + (hi - lo) * t], axis=-1)  # (..., L, S)
    n_out = t.size
    r = np.concatenate([np.repeat(loc[..., 0, :, None], 2, axis=-1), np.repeat(loc[..., 1, :, None], n_out, axis=-1)], axis=-1)
    return r * np.cos(p), r * np.sin(p)


def _halfplane_vertices(h: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Vertices of the polygon  {x : <x, (cos t_k, sin t_k)> <= h_k}.

    ``theta`` (..., K) increasing by a constant step < pi, ``h`` (..., K).
    The half-planes are tangent to a convex set, so vertex k is the
    intersection of lines k and k+1.  Returns (..., K, 2)."""
    h1 = np.roll(h, -1, axis=-1)
    t1 = np.roll(theta, -1, axis=-1)
    s = np.sin(t1 - theta)
    x = (h * np.sin(t1) - h1 * np.sin(theta)) / s
    y = (h1 * np.cos(theta) - h * np.cos(t1)) / s
    return np.stack([x, y], axis=-1)


def box_margin(loc: np.ndarray, margin: tuple[float, float] = DEFAULT_MARGIN) -> np.ndarray:
    """Relative safety margin of the creation step, per configuration and level.

    ``margin = (m0, k)`` gives ``m0 + k * s`` where s is the largest relative
    size of the four polar boxes (half the heading width in radians, or the
    distance half-width over its midpoint).  The error of the sampled
    support function is second order in the box size, hence relative to the
    width it grows like s; adversarial maximisation (coordinate ascent from
    the best grid point) over 8-D boxes measured a worst relative excess of
    0.13 s with 3 heading samples (0.28 s with 2), for distance imprecision
    5-40 % and heading 2-20 degrees; k = 0.3 keeps a factor above 2."""
    m0, k = margin
    s_phi = 0.5 * (loc[..., 3, :] - loc[..., 2, :])
    s_r = (loc[..., 1, :] - loc[..., 0, :]) / np.maximum(loc[..., 1, :] + loc[..., 0, :], 1e-12)
    s = np.maximum(s_phi, s_r).max(axis=-2)
    return m0 + k * s


def det_margin(loc4: np.ndarray, x: np.ndarray, y: np.ndarray, phi_samples: int) -> np.ndarray:
    """Rigorous bound of the error of the sampled range of det X, (u, L).

    det X = cross(B - A, C - A) is affine in each point separately, so over
    the product of the convex hulls of the sample points its extremes are at
    sample points.  Each polar box (annular sector) lies within its samples'
    hull dilated by eps = r_hi (1 - cos(delta / 2)), delta the heading step
    (the outer arc's bulge beyond its chords; the inner arc lies inside the
    hull).  Perturbing A, B, C by at most eps_a, eps_b, eps_c changes the
    determinant by at most
    ``|AB| (eps_a + eps_c) + |AC| (eps_a + eps_b) + (eps_a + eps_b)(eps_a + eps_c)``."""
    delta = (loc4[:, :3, 3, :] - loc4[:, :3, 2, :]) / max(phi_samples - 1, 1)
    eps = loc4[:, :3, 1, :] * (1.0 - np.cos(0.5 * delta))  # (u, 3, L)
    if phi_samples < 2:
        eps = loc4[:, :3, 1, :] - loc4[:, :3, 0, :] + loc4[:, :3, 1, :] * (loc4[:, :3, 3, :] - loc4[:, :3, 2, :])

    def far(i, j):
        dx = x[:, i, :, :, None] - x[:, j, :, None, :]
        dy = y[:, i, :, :, None] - y[:, j, :, None, :]
        return np.sqrt((dx * dx + dy * dy).max(axis=(-1, -2))) + eps[:, i] + eps[:, j]

    ea, eb, ec = eps[:, 0], eps[:, 1], eps[:, 2]
    return far(0, 1) * (ea + ec) + far(0, 2) * (ea + eb) + (ea + eb) * (ea + ec)


@dataclass
class BetaSets:
    """Result of :func:`beta_sets` for a batch of U configurations.

    The beta-set of a configuration is the union of the convex polygons of
    its rows (``owner[row]`` = configuration): one row, or ``4`` when the
    input box was subdivided (near-singular configurations)."""

    ok: np.ndarray  # (U,) bool: invertible
    det_lo: np.ndarray  # (U,) support of det X (with margin)
    det_hi: np.ndarray
    poly: np.ndarray  # (R, NL, K_BETA, 2): vertices (beta_A, beta_B) per alpha-cut
    owner: np.ndarray  # (R,) configuration of each row, non-decreasing
    mid: np.ndarray  # (U, 3): exact beta of the core midpoints
    reasons: list = field(default_factory=list)  # (U,) str or None


def _polys(loc4: np.ndarray, margin, phi_samples: int, chunk: int):
    """Outer beta polygons and det X range of boxes ``loc4`` (U, 4, 4, NL)."""
    U = loc4.shape[0]
    polys = np.empty((U, NL, K_BETA, 2))
    det_lo = np.empty(U)
    det_hi = np.empty(U)
    for s0 in range(0, U, chunk):
        sl = slice(s0, min(U, s0 + chunk))
        x, y = _sector_samples(loc4[sl], phi_samples)  # (u, 4, L, S)
        ax, ay = x[:, 0, :, :, None, None, None], y[:, 0, :, :, None, None, None]
        bx, by = x[:, 1, :, None, :, None, None], y[:, 1, :, None, :, None, None]
        cx, cy = x[:, 2, :, None, None, :, None], y[:, 2, :, None, None, :, None]
        dx, dy = x[:, 3, :, None, None, None, :], y[:, 3, :, None, None, None, :]
        det = _cross(bx - ax, by - ay, cx - ax, cy - ay)  # (u, L, S, S, S, 1)
        u = det.shape[0]
        mg = box_margin(loc4[sl], margin)  # (u, L)
        dflat = det.reshape(u, NL, -1)
        md = det_margin(loc4[sl], x, y, phi_samples)
        dl, dh = dflat.min(axis=2) - md, dflat.max(axis=2) + md
        det_lo[sl], det_hi[sl] = dl[:, 0], dh[:, 0]
        bad = (dl[:, 0] <= 0.0) & (dh[:, 0] >= 0.0)
        # beta only where the determinant keeps its sign (else refused anyway)
        safe = np.where(bad[:, None, None, None, None, None], 1.0, det)
        na = _cross(bx - dx, by - dy, cx - dx, cy - dy)
        nb = _cross(cx - dx, cy - dy, ax - dx, ay - dy)
        ba = (na / safe).reshape(u, NL, -1)
        bb = (nb / safe).reshape(u, NL, -1)
        # support function of the sample set in K_BETA directions
        h = (ba[..., None] * _DB[:, 0] + bb[..., None] * _DB[:, 1]).max(axis=2)  # (u, L, K)
        w = h + np.roll(h, K_BETA // 2, axis=-1)
        h = h + mg[..., None] * w + 1e-12
        polys[sl] = _halfplane_vertices(h, np.broadcast_to(_TB, h.shape))
    return polys, det_lo, det_hi


def _split_dims(loc4: np.ndarray) -> list[tuple[int, int]]:
    """The two input intervals (point, 0 distance / 2 heading) whose support
    moves beta the most, by central differences at the box centre."""
    c = 0.5 * (loc4[:, 0::2, 0] + loc4[:, 1::2, 0])  # (4, 2): r, phi centre of each point
    half = 0.5 * (loc4[:, 1::2, 0] - loc4[:, 0::2, 0])
    sens = []
    for i in range(4):
        for k in range(2):
            lo, hi = c.copy(), c.copy()
            lo[i, k] -= half[i, k]
            hi[i, k] += half[i, k]
            pts = [np.stack([q[:, 0] * np.cos(q[:, 1]), q[:, 0] * np.sin(q[:, 1])], axis=-1) for q in (lo, hi)]
            b = [barycentric(p[0], p[1], p[2], p[3])[0] for p in pts]
            sens.append((float(np.abs(b[1] - b[0]).sum()), i, 2 * k))
    sens.sort(reverse=True)
    return [(i, k) for _, i, k in sens[:2]]


def _subboxes(loc4: np.ndarray) -> np.ndarray:
    """Four sub-boxes (4, 4, 4, NL) covering ``loc4`` (4, 4, NL): each of the two
    most sensitive intervals halved, at every level."""
    (i1, k1), (i2, k2) = _split_dims(loc4)
    out = np.repeat(loc4[None], 4, axis=0)
    for j, (h1, h2) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
        for (i, k), h in (((i1, k1), h1), ((i2, k2), h2)):
            lo, hi = loc4[i, k], loc4[i, k + 1]
            m = 0.5 * (lo + hi)
            if h == 0:
                out[j, i, k + 1] = m
            else:
                out[j, i, k] = m
    return out


def beta_sets(loc4: np.ndarray, margin: tuple[float, float] = DEFAULT_MARGIN, phi_samples: int = DEFAULT_PHI_SAMPLES,
              chunk: int = 4, split_below: float = DEFAULT_SPLIT, max_depth: int = 2) -> BetaSets:
    """Fuzzy beta-vectors of eq. (1) for a batch ``loc4`` of shape (U, 4, 4, NL).

    ``loc4[u, i]`` is the fuzzy polar location of A, B, C, D (i = 0..3) when
    the unit is created.  See the module docstring for the method.  A
    near-singular configuration (|det X| varying by more than ``1 /
    split_below`` over the support) has a strongly curved beta-set, which one
    convex polygon would over-cover; its input box is subdivided in four
    (interval subdivision), recursively up to ``max_depth`` times while a
    piece is still near-singular, and the set is kept as the union of the
    pieces' polygons.  (Measured on the bench's configurations: threshold
    0.1 / 0.15 / 0.2 / 0.3 gives width-ratio p95 1.48 / 1.45 / 1.38 / 1.31
    for 5 / 9 / 19 / 81 % more polygons to evaluate at every use.)"""
    loc4 = np.asarray(loc4, dtype=float)
    U = loc4.shape[0]
    polys, det_lo, det_hi = _polys(loc4, margin, phi_samples, chunk)
    ok = ~((det_lo <= 0.0) & (det_hi >= 0.0))
    # rows: (owner, box, polygon, det range); split near-singular rows, recursively
    row_owner = np.arange(U)
    row_box, row_poly, row_dl, row_dh = loc4, polys, det_lo, det_hi
    for _ in range(max_depth if split_below > 0 else 0):
        amin = np.minimum(np.abs(row_dl), np.abs(row_dh))
        amax = np.maximum(np.abs(row_dl), np.abs(row_dh))
        split = ok[row_owner] & (amin < split_below * amax)
        if not np.any(split):
            break
        su = np.nonzero(split)[0]
        sub = np.concatenate([_subboxes(row_box[r]) for r in su])
        sp, sdl, sdh = _polys(sub, margin, phi_samples, chunk)
        keep = ~split
        # assemble keeping rows grouped by owner (stable order)
        own = np.concatenate([row_owner[keep], np.repeat(row_owner[su], 4)])
        order = np.argsort(own, kind="stable")
        row_owner = own[order]
        row_box = np.concatenate([row_box[keep], sub])[order]
        row_poly = np.concatenate([row_poly[keep], sp])[order]
        row_dl = np.concatenate([row_dl[keep], sdl])[order]
        row_dh = np.concatenate([row_dh[keep], sdh])[order]
    rows, owner = [row_poly], row_owner
    # crisp beta of the core midpoints (Prescott's exact value there)
    mids = loc_center_xy(loc4)  # (U, 4, 2)
    mid, _ = barycentric(mids[:, 0], mids[:, 1], mids[:, 2], mids[:, 3])
    reasons = [None if o else f"det X support [{lo:.4g}, {hi:.4g}] holds 0: matrix cannot be inverted"
               for o, lo, hi in zip(ok, det_lo, det_hi)]
    return BetaSets(ok=ok, det_lo=det_lo, det_hi=det_hi, poly=np.concatenate(rows) if rows else polys,
                    owner=np.asarray(owner, dtype=np.int64), mid=mid, reasons=reasons)


def union_rows(out: np.ndarray, owner: np.ndarray) -> np.ndarray:
    """Union (hull per alpha-cut) of row estimates (R, 4, L) of the same
    configuration; ``owner`` non-decreasing.  Rows of one configuration share
    the heading frame (same centre), so headings combine by min / max."""
    if out.shape[0] == 0:
        return out
    starts = np.concatenate([[0], np.nonzero(np.diff(owner))[0] + 1])
    if starts.size == out.shape[0]:
        return out
    res = np.empty((starts.size,) + out.shape[1:])
    res[:, 0] = np.minimum.reduceat(out[:, 0], starts, axis=0)
    res[:, 1] = np.maximum.reduceat(out[:, 1], starts, axis=0)
    res[:, 2] = np.minimum.reduceat(out[:, 2], starts, axis=0)
    res[:, 3] = np.maximum.reduceat(out[:, 3], starts, axis=0)
    full = res[:, 3] - res[:, 2] >= TWO_PI
    if np.any(full):
        c = 0.5 * (res[:, 2] + res[:, 3])
        res[:, 2] = np.where(full, c - math.pi, res[:, 2])
        res[:, 3] = np.where(full, c + math.pi, res[:, 3])
    return res


def estimate(bs: BetaSets, loc3: np.ndarray) -> np.ndarray:
    """Equation (2) for every configuration of ``bs`` (ok ones only are
    meaningful) from current locations ``loc3`` (U, 3, 4, NL): (U, 4, NL)."""
    o = bs.owner
    return nest(union_rows(apply_beta(bs.poly, bs.mid[o], loc3[o]), o))


def poly_beta_box(poly: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-component fuzzy beta-vector (the bounding box of the polygon).

    ``poly`` (..., NL, K, 2) -> lo, hi of shape (..., 3, NL)."""
    b3 = np.concatenate([poly, 1.0 - poly.sum(axis=-1, keepdims=True)], axis=-1)  # (..., L, K, 3)
    lo = np.moveaxis(b3.min(axis=-2), -1, -2)
    hi = np.moveaxis(b3.max(axis=-2), -1, -2)
    lo = np.minimum.accumulate(lo[..., ::-1], axis=-1)[..., ::-1]
    hi = np.maximum.accumulate(hi[..., ::-1], axis=-1)[..., ::-1]
    return lo, hi


def apply_beta(poly: np.ndarray, mid: np.ndarray, loc3: np.ndarray, centers: np.ndarray | None = None,
               k_out: int = K_OUT) -> np.ndarray:
    """Equation (2) with tight outer alpha-cuts, vectorised.

    ``poly`` (U, L, K_BETA, 2) beta polygons, ``mid`` (U, 3) crisp beta of the
    cores, ``loc3`` (U, 3, 4, L) current fuzzy locations of A, B, C.  L is any
    number of levels (all of LEVELS, or a selection of them); ``centers``
    (U, 3, 2) are the cartesian core midpoints of A, B, C (default: from the
    last level given), used only to orient the half-planes; ``k_out`` the
    number of half-planes (4: the radial/tangential box, a cheap but looser
    outer bound, used to screen candidates).  Returns the
    loc array (U, 4, L) of D.  Nesting across levels is *not* enforced here
    (see :func:`nest`)."""
    # direction of the estimate's centre (from the cores), and K_OUT
    # directions around it, so that the radial and tangential directions are
    # always among the half-planes
    c = loc_center_xy(loc3) if centers is None else centers  # (U, 3, 2)
    cen = np.einsum("ui,uij->uj", mid, c)
    tc = np.arctan2(cen[:, 1], cen[:, 0])  # (U,)
    theta = tc[:, None] + (_KO if k_out == K_OUT else TWO_PI * np.arange(k_out) / k_out)  # (U, K)
    # layout (U, L, 3, K): levels, points, directions
    r_lo = np.swapaxes(loc3[:, :, 0, :], 1, 2)[..., None]  # (U, L, 3, 1)
    r_hi = np.swapaxes(loc3[:, :, 1, :], 1, 2)[..., None]
    p_lo = np.swapaxes(loc3[:, :, 2, :], 1, 2)[..., None]
    p_hi = np.swapaxes(loc3[:, :, 3, :], 1, 2)[..., None]
    th = theta[:, None, None, :]  # (U, 1, 1, K)
    # exact range of <P_i, d_k> = r cos(phi - t_k) over the sector
    cl, ch = _interval_cos_diff(p_lo, p_hi, th)  # (U, L, 3, K)
    M = np.where(ch >= 0.0, r_hi * ch, r_lo * ch)
    m = np.where(cl >= 0.0, r_lo * cl, r_hi * cl)
    # beta polygon vertices with the third component: (U, L, V, 3)
    b3 = np.concatenate([poly, 1.0 - poly.sum(axis=-1, keepdims=True)], axis=-1)
    # sum_i max(b_i M_i, b_i m_i) = b+ . M - b- . m  (M >= m); written out
    # rather than as matmul, which would load BLAS and its buffers (~6 MB)
    bp, bn = np.maximum(b3, 0.0)[..., None], np.maximum(-b3, 0.0)[..., None]  # (U, L, V, 3, 1)
    Mv, mv = M[:, :, None], m[:, :, None]  # (U, L, 1, 3, K)
    g = bp[..., 0, :] * Mv[..., 0, :] - bn[..., 0, :] * mv[..., 0, :]
    for i in (1, 2):
        g += bp[..., i, :] * Mv[..., i, :] - bn[..., i, :] * mv[..., i, :]  # (U, L, V, K)
    h = g.max(axis=2)  # (U, L, K)
    thl = np.broadcast_to(theta[:, None, :], h.shape)
    V = _halfplane_vertices(h, thl)  # (U, L, K, 2)
    vx, vy = V[..., 0], V[..., 1]
    rmax = np.sqrt((vx * vx + vy * vy).max(axis=-1))
    # nearest point of the polygon to the origin: min distance to its edges
    wx, wy = np.roll(vx, -1, axis=-1) - vx, np.roll(vy, -1, axis=-1) - vy
    ww = wx * wx + wy * wy
    t = np.clip(-(vx * wx + vy * wy) / np.where(ww > 0, ww, 1.0), 0.0, 1.0)
    qx, qy = vx + t * wx, vy + t * wy
    rmin = np.sqrt((qx * qx + qy * qy).min(axis=-1))
    inside = np.all(h >= 0.0, axis=-1)
    rel = np.mod(np.arctan2(vy, vx) - tc[:, None, None] + math.pi, TWO_PI) - math.pi
    plo = tc[:, None] + rel.min(axis=-1)
    phi = tc[:, None] + rel.max(axis=-1)
    rmin = np.where(inside, 0.0, rmin)
    plo = np.where(inside, tc[:, None] - math.pi, plo)
    phi = np.where(inside, tc[:, None] + math.pi, phi)
    return np.stack([rmin, rmax, plo, phi], axis=1)


def nest(loc: np.ndarray) -> np.ndarray:
    """Make alpha-cuts nested by widening lower cuts to hold the upper ones
    (keeps an outer bound)."""
    out = np.empty_like(loc)
    out[..., 0, :] = np.minimum.accumulate(loc[..., 0, ::-1], axis=-1)[..., ::-1]
    out[..., 1, :] = np.maximum.accumulate(loc[..., 1, ::-1], axis=-1)[..., ::-1]
    out[..., 2, :] = np.minimum.accumulate(loc[..., 2, ::-1], axis=-1)[..., ::-1]
    out[..., 3, :] = np.maximum.accumulate(loc[..., 3, ::-1], axis=-1)[..., ::-1]
    return out


def _imprecision_cut(loc1: np.ndarray, lam: float, beta: float) -> np.ndarray:
    """Equation (3) from a single-level loc array (..., 4, 1) at alpha = 0.7."""
    i_d = loc1[..., 1, 0] - loc1[..., 0, 0]
    i_h = np.minimum(loc1[..., 3, 0] - loc1[..., 2, 0], TWO_PI)
    return lam * np.tanh(beta * i_d) + (1.0 - lam) * i_h / TWO_PI


SIGHTED = -1
UNLOCATED = -2


class BetaNetwork:
    """The two-layer network of section 3.1: object-units and beta-units.

    Object-units are rows of arrays (``est`` loc arrays, ``imp`` the
    imprecision of eq. (3), ``source``: SIGHTED, UNLOCATED or the beta-unit
    that computed the estimate).  Beta-unit ``u`` encodes ``inputs[u] / out[u]``
    with its beta polygon per alpha-cut.  Beta-units are never removed.

    Parameters: ``lam``, ``beta`` of eq. (3); ``margin``, ``phi_samples`` of the
    creation step (:func:`beta_sets`); ``prefer_sighted``: if true a sighted
    landmark keeps its sighting (the paper keeps the least imprecise, the
    default); ``rel_tol``: a new estimate replaces the old one only if its
    imprecision is lower by this fraction (guarantees a finite fixed point).
    """

    def __init__(self, lam: float = 0.2, beta: float = 1.0, margin: tuple[float, float] = DEFAULT_MARGIN,
                 phi_samples: int = DEFAULT_PHI_SAMPLES, prefer_sighted: bool = False, rel_tol: float = 1e-3,
                 max_rounds: int = 10_000):
        self.lam, self.beta = float(lam), float(beta)
        self.margin = tuple(margin)
        self.phi_samples = int(phi_samples)
        self.prefer_sighted = bool(prefer_sighted)
        self.rel_tol = float(rel_tol)
        self.max_rounds = int(max_rounds)
        self.index: dict[Hashable, int] = {}
        self.codes: list[Hashable] = []
        cap = 16
        self.est = np.zeros((cap, 4, NL))
        self.imp = np.full(cap, np.inf)
        self.source = np.full(cap, UNLOCATED, dtype=np.int64)
        self.n_obj = 0
        self.sighted: dict[int, int] = {}  # this viewframe's sightings (kept even if an estimate replaces them)
        self.sight_locs = np.zeros((0, 4, NL))
        ucap = 16
        self.u_in = np.zeros((ucap, 3), dtype=np.int64)
        self.u_out = np.zeros(ucap, dtype=np.int64)
        self.u_mid = np.zeros((ucap, 3))
        self.n_units = 0
        # beta-set rows (one convex polygon each; several for a subdivided unit)
        self.r_poly = np.zeros((ucap, NL, K_BETA, 2))
        self.r_unit = np.zeros(ucap, dtype=np.int64)
        self.u_row0 = np.zeros(ucap, dtype=np.int64)
        self.u_nrows = np.zeros(ucap, dtype=np.int64)
        self.n_rows = 0
        self.unit_keys: dict[tuple, int] = {}
        self.refused: dict[tuple, tuple[str, float]] = {}
        self.counters = {"beta_created": 0, "beta_refused": 0, "propagations": 0, "rounds": 0,
                         "screened": 0, "evaluated": 0, "improved": 0}

    # ------------------------------------------------------------ object-units
    def object_unit(self, code: Hashable) -> int:
        """Index of the object-unit of ``code``, created on first sight."""
        i = self.index.get(code)
        if i is not None:
            return i
        i = self.n_obj
        if i == self.est.shape[0]:
            cap = 2 * i
            self.est = np.concatenate([self.est, np.zeros((cap - i, 4, NL))])
            self.imp = np.concatenate([self.imp, np.full(cap - i, np.inf)])
            self.source = np.concatenate([self.source, np.full(cap - i, UNLOCATED, dtype=np.int64)])
        self.index[code] = i
        self.codes.append(code)
        self.n_obj += 1
        return i

    def activate(self, sightings: dict) -> np.ndarray:
        """Start a viewframe: forget every estimate, set the sighted ones.

        ``sightings``: code -> (distance Fuzzy, heading Fuzzy) or a (4, NL)
        loc array.  Returns the indices of the sighted object-units."""
        n = self.n_obj
        self.imp[:n] = np.inf
        self.source[:n] = UNLOCATED
        self.sighted, self.sight_locs = {}, np.zeros((0, 4, NL))
        if not sightings:
            return np.zeros(0, dtype=np.int64)
        idx = np.fromiter((self.object_unit(c) for c in sightings), dtype=np.int64, count=len(sightings))
        locs = np.array([v if isinstance(v, np.ndarray) else (v[0].lo, v[0].hi, v[1].lo, v[1].hi)
                         for v in sightings.values()], dtype=float)
        self.est[idx] = locs
        self.imp[idx] = imprecision_loc(locs, self.lam, self.beta)
        self.source[idx] = SIGHTED
        self.sighted = {int(i): k for k, i in enumerate(idx.tolist())}  # object-unit -> row of sight_locs
        self.sight_locs = locs
        return idx

    def located_mask(self) -> np.ndarray:
        return self.source[: self.n_obj] != UNLOCATED

    def location(self, code: Hashable) -> np.ndarray | None:
        i = self.index.get(code)
        if i is None or self.source[i] == UNLOCATED:
            return None
        return self.est[i]

    # -------------------------------------------------------------- beta-units
    @staticmethod
    def key(abc: Iterable[Hashable], d: Hashable) -> tuple:
        return (frozenset(abc), d)

    def has_unit(self, abc, d) -> bool:
        return self.key(abc, d) in self.unit_keys

    def create_units(self, configs: list[tuple[tuple, Hashable]], locs: np.ndarray | None = None) -> list[tuple[bool, str | None]]:
        """Create beta-units ABC/D (eq. 1) for ``configs`` [((a, b, c), d), ...].

        ``locs`` (U, 4, 4, NL): the fuzzy locations of A, B, C, D; by default
        their current estimates (which must be located).  Existing units are
        skipped (reported ok).  A non-invertible configuration is refused and
        recorded in ``refused`` with its reason.  Returns (ok, reason) each."""
        out: list[tuple[bool, str | None]] = [(True, None)] * len(configs)
        todo = [k for k, (abc, d) in enumerate(configs) if self.key(abc, d) not in self.unit_keys]
        if not todo:
            return out
        if locs is None:
            ids = np.array([[self.index[c] for c in (*configs[k][0], configs[k][1])] for k in todo], dtype=np.int64)
            if np.any(self.source[ids] == UNLOCATED):
                raise ValueError("create_units needs located landmarks")
            L4 = self.est[ids]
        else:
            L4 = np.asarray(locs, dtype=float)[todo]
        bs = beta_sets(L4, self.margin, self.phi_samples)
        for j, k in enumerate(todo):
            abc, d = configs[k]
            key = self.key(abc, d)
            if not bs.ok[j]:
                self.refused[key] = (bs.reasons[j], float(imprecision_loc(L4[j], self.lam, self.beta).sum()))  # eq. (3) sum
                self.counters["beta_refused"] += 1
                out[k] = (False, bs.reasons[j])
                continue
            ids = [self.object_unit(c) for c in (*abc, d)]
            u = self.n_units
            if u == self.u_out.shape[0]:
                cap = 2 * u
                self.u_in = np.concatenate([self.u_in, np.zeros((cap - u, 3), dtype=np.int64)])
                self.u_out = np.concatenate([self.u_out, np.zeros(cap - u, dtype=np.int64)])
                self.u_mid = np.concatenate([self.u_mid, np.zeros((cap - u, 3))])
                self.u_row0 = np.concatenate([self.u_row0, np.zeros(cap - u, dtype=np.int64)])
                self.u_nrows = np.concatenate([self.u_nrows, np.zeros(cap - u, dtype=np.int64)])
            rows = bs.poly[bs.owner == j]
            r0, nr = self.n_rows, rows.shape[0]
            while r0 + nr > self.r_unit.shape[0]:
                cap = 2 * self.r_unit.shape[0]
                self.r_poly = np.concatenate([self.r_poly, np.zeros((cap - self.r_poly.shape[0], NL, K_BETA, 2))])
                self.r_unit = np.concatenate([self.r_unit, np.zeros(cap - self.r_unit.shape[0], dtype=np.int64)])
            self.r_poly[r0:r0 + nr] = rows
            self.r_unit[r0:r0 + nr] = u
            self.n_rows += nr
            self.u_row0[u], self.u_nrows[u] = r0, nr
            self.u_in[u] = ids[:3]
            self.u_out[u] = ids[3]
            self.u_mid[u] = bs.mid[j]
            self.unit_keys[key] = u
            self.refused.pop(key, None)
            self.n_units += 1
            self.counters["beta_created"] += 1
        return out

    def unit_list(self) -> list[tuple[tuple, Hashable]]:
        c = self.codes
        return [((c[a], c[b], c[cc]), c[d]) for (a, b, cc), d in zip(self.u_in[: self.n_units].tolist(), self.u_out[: self.n_units].tolist())]

    def beta_vector(self, abc, d) -> tuple[Fuzzy, Fuzzy, Fuzzy]:
        """The fuzzy beta-vector of eq. (1) of unit ABC/D, per component (in
        the unit's stored input order): the bounding box of its beta-set."""
        u = self.unit_keys[self.key(abc, d)]
        r0, nr = self.u_row0[u], self.u_nrows[u]
        lo, hi = poly_beta_box(self.r_poly[r0:r0 + nr])  # (nr, 3, NL)
        lo, hi = lo.min(axis=0), hi.max(axis=0)
        return tuple(Fuzzy(lo[i], hi[i], check=False) for i in range(3))

    def _eval(self, units: np.ndarray, levels=None, centers: np.ndarray | None = None,
              k_out: int = K_OUT) -> np.ndarray:
        """Eq. (2) for ascending unit indices from current estimates, the
        union over each unit's rows: (len(units), 4, L)."""
        mask = np.zeros(self.n_units, dtype=bool)
        mask[units] = True
        rows = np.nonzero(mask[self.r_unit[: self.n_rows]])[0]
        ru = self.r_unit[rows]
        loc3 = self.est[self.u_in[ru]]
        poly = self.r_poly[rows]
        if levels is not None:
            poly, loc3 = poly[:, levels], loc3[..., levels]
        if centers is None:
            centers = loc_center_xy(self.est[self.u_in[ru]])
        elif rows.size != len(units):
            pos = np.searchsorted(units, ru)
            centers = centers[pos]
        return union_rows(apply_beta(poly, self.u_mid[ru], loc3, centers, k_out), ru)

    def evaluate(self, units: np.ndarray) -> np.ndarray:
        """Equation (2) for the given units from current estimates: (U, 4, NL)."""
        units = np.asarray(units, dtype=np.int64)
        order = np.argsort(units, kind="stable")
        out = np.empty((units.size, 4, NL))
        out[order] = nest(self._eval(units[order]))
        return out

    # ------------------------------------------------------------- propagation
    def propagate(self) -> int:
        """Propagate to a fixed point (section 3.1); returns the rounds run.

        Each round evaluates, in one vectorised batch, every beta-unit whose
        three inputs are located and one of which changed (all units in the
        first round): first at the 0.7 alpha-cut only (that is all eq. (3)
        needs) with the looser radial/tangential box (``K_SCREEN``), then fully
        for the best candidate of each target whose imprecision it beats by
        ``rel_tol``; the full estimate must beat it too to be kept."""
        self.counters["propagations"] += 1
        n = self.n_units
        if n == 0:
            return 0
        ins, out = self.u_in[:n], self.u_out[:n]
        dirty = np.ones(n, dtype=bool)
        rounds = 0
        L7 = [LEVEL_07]
        while rounds < self.max_rounds:
            located = self.source[: self.n_obj] != UNLOCATED
            act = dirty & located[ins].all(axis=1)
            if self.prefer_sighted:
                act &= self.source[out] != SIGHTED
            idx = np.nonzero(act)[0]
            if idx.size == 0:
                break
            rounds += 1
            centers = loc_center_xy(self.est[ins[idx]])
            scr = self._eval(idx, L7, centers, k_out=K_SCREEN)
            imp_c = _imprecision_cut(scr, self.lam, self.beta)
            tgt = out[idx]
            cur = self.imp[tgt]
            cand = imp_c < cur * (1.0 - self.rel_tol)
            self.counters["screened"] += int(idx.size)
            if not cand.any():
                break
            idx, tgt, imp_c, centers = idx[cand], tgt[cand], imp_c[cand], centers[cand]
            order = np.lexsort((imp_c, tgt))
            first = np.ones(order.size, dtype=bool)
            first[1:] = tgt[order][1:] != tgt[order][:-1]
            w = np.sort(order[first])  # ascending, as idx is
            full = nest(self._eval(idx[w], None, centers[w]))
            imp_f = imprecision_loc(full, self.lam, self.beta)
            tw = tgt[w]
            ok = imp_f < self.imp[tw] * (1.0 - self.rel_tol)
            self.counters["evaluated"] += int(w.size)
            if not ok.any():
                break
            tw = tw[ok]
            self.est[tw] = full[ok]
            self.imp[tw] = imp_f[ok]
            self.source[tw] = idx[w][ok]
            self.counters["improved"] += int(tw.size)
            changed = np.zeros(self.n_obj, dtype=bool)
            changed[tw] = True
            dirty = changed[ins].any(axis=1)
        self.counters["rounds"] += rounds
        return rounds
