"""The Vision system's label detector (paper section 6.2) and its geometry.

Detection, at each of several binarisation thresholds (``DetectorParams``):

1. binarise (ink -> foreground) and *close* with a vertical 1 x 3 element,
   which fills noise holes in the bars without ever joining two bars (done
   as one grey-level opening, which binarised at any threshold is exactly
   the binary closing at that threshold);
2. scan every ``row_step``-th row for runs: a window of five dark runs
   alternating with four light runs whose widths are equal (within a
   tolerance), with light on both sides, is a candidate.  Vectorised: the
   rows of all thresholds are stacked and scanned in one pass, no Python
   loop over pixels or rows.  A cheap test on the grey row drops candidates
   without bar/gap contrast or without light in the left quiet zone.

The candidates of all thresholds are grouped (same centre column, contiguous
rows), groups too short for a label are dropped, and each remaining group is
verified once on the grey image:

3. the bar centre lines are fitted over the group's rows, and a 1-D
   projective map from label position to column (perspective) to the five
   centres; black and white levels are measured at the bars and gaps (each
   bar the same ink, each gap the same paper), their midpoint is the local
   threshold;
4. each bar is followed up and down to its ends (sub-pixel); the five bars
   must have consistent heights on straight top and bottom lines, a height /
   width ratio a real label can show, white gaps all the way down, light
   quiet zones left (two modules: a sixth bar would show) and right, and
   paper above and below (a label cut short by an occluder is refused);
5. the code column is read to the right of the bars where the label
   standard puts it, three samples per square, which must agree and each be
   clearly black or white; codes outside 1..30 are rejected.

Geometry: the distance from the bars' height in pixels (the elevations of
their top and bottom rays, exact with tilt, for ``BAR_HEIGHT_M`` times the
landmark's scale), moved from the label to the box's centre using the
foreshortening; the heading from the label centre's column and the pan; both
as fuzzy numbers whose spread grows with distance as a stereo estimate's
would (d^2 / scale for distance).  ``Confirmer`` keeps the paper's rule that
a code be seen several times before it is reported.
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import cv2
import numpy as np

from schemas import label as L
from services.core.fuzzy import Fuzzy, wrap_angle
from services.core.robot import box_half_side

_CLOSE_KERNEL = cv2.getStructuringElement(cv2.MORPH_RECT, (1, 3))


@dataclass(frozen=True)
class DetectorParams:
    thresholds: tuple[int, ...] = (25, 40, 60, 85, 115, 150, 190)
    row_step: int = 3                 # scan every row_step-th row
    close: bool = True
    min_module_px: float = 1.6        # narrowest bar width read
    max_module_px: float = 90.0
    width_tol: float = 0.34           # each bar (gap) within this fraction of the bars' (gaps') mean
    abs_tol_px: float = 1.3           # ... or within this many pixels
    min_contrast: float = 18.0        # white - black grey levels
    cell_margin: float = 0.22         # a code sample must be this fraction of the contrast from the threshold
    min_thresholds: int = 1           # thresholds at which the pattern must be found
    max_view_deg: float = 78.0        # most oblique label accepted (foreshortening)
    paper_margin: float = 0.25        # the sheet's top and bottom margins: at least this fraction of the contrast above the threshold
    robust: bool = False              # second chances: local ink and paper levels (glare, uneven light), a smoothed pass
    smooth_sigma: float = 1.0         # the robust mode's second pass: the image smoothed with this Gaussian, px
    flat_sigma: float = 12.0          # ... and its third: the image over its local mean (a Gaussian of this), px
    side_margin: float = 0.25         # ... and against the paper of either side alone, on the same side of half way by this
    local_margin: float = 0.2         # ... a code sample read against local levels: this far (of the ink's depth) from half way
    white_min: float = 0.8            # ... a white square at least this far from the bars' ink to their paper, on its row
    light_step: float = 0.4           # ... the paper beside the code changing by more than this (of the ink's depth) a square: refused
    cross_check: bool = True          # ... a code read at the one threshold (or in the top-hat look) must not read otherwise against the paper beside it
    tophat_px: int = 45               # ... and its fourth look: the ink's depth below the paper within this many px along a row (0: off)


@dataclass(frozen=True)
class Detection:
    """One label found in one image (pixels: u right, v down, centres at integers)."""

    code: int
    u: float                  # label centre (the sheet's centre), column
    v: float                  # label centre, row
    bar_height_px: float      # height of the bars at the label centre column
    bar_width_px: float       # bar (module) width along the rows
    threshold_count: int      # how many thresholds found the bar pattern
    top_v: float = 0.0        # bars' top and bottom rows at column u
    bottom_v: float = 0.0
    cos_view: float = 1.0     # foreshortening: cos of the angle between the view and the label's normal
    skew: float = 0.0         # (last bar height - first bar height) / height: > 0 when the left side is farther
    contrast: float = 0.0     # white - black grey levels
    bars_u: tuple[float, float] = (0.0, 0.0)   # first bar's left edge, last bar's right edge (at v)
    ends_rms_px: float = 0.0  # scatter of the bars' ends about their top and bottom lines (3 fitted values each)
    local_levels: bool = False  # read against local ink and paper levels (the robust second chance)


# ------------------------------------------------------------ row scanning
_NEXT_T: dict[tuple[int, ...], np.ndarray] = {}


def _next_threshold(thresholds: tuple[int, ...]) -> np.ndarray:
    """Lookup table: grey v -> the lowest threshold >= v (255 if none)."""
    t = _NEXT_T.get(thresholds)
    if t is None:
        t = np.full(256, 255, np.uint8)
        for v in sorted(set(thresholds), reverse=True):
            t[:v + 1] = v
        _NEXT_T[thresholds] = t
    return t


def _transitions(rows: np.ndarray, thresholds: tuple[int, ...]) -> np.ndarray:
    """Where the binarised rows change, for every threshold at once.

    The result is what ``np.flatnonzero(pad[:, 1:] != pad[:, :-1])`` gives
    for the stack ``pad`` (nt * R, W + 2) of the rows binarised at each
    threshold (ink = grey <= t, as ``cv2.THRESH_BINARY_INV``), each padded
    with a light column on both sides: runs of ink start and end alternately,
    row by row.  But it is found on the grey rows, once: two neighbouring
    pixels (lo, hi) = (min, max) differ at threshold t when lo <= t < hi, and
    few pairs differ at any threshold, so the stack is never built."""
    R, W = rows.shape
    if any(not 0 <= t <= 254 for t in thresholds):          # the light padding would be ink
        pad = np.zeros((len(thresholds) * R, W + 2), np.uint8)
        for ti, t in enumerate(thresholds):
            cv2.threshold(rows, t, 1, cv2.THRESH_BINARY_INV, dst=pad[ti * R:(ti + 1) * R, 1:-1])
        return np.flatnonzero(pad[:, 1:] != pad[:, :-1])
    ext = np.full((R, W + 2), 255, np.uint8)
    ext[:, 1:-1] = rows
    a, b = ext[:, :-1], ext[:, 1:]
    lo, hi = np.minimum(a, b), np.maximum(a, b)                 # (R, W + 1)
    # a pair differs at some threshold iff the lowest threshold >= lo is < hi
    q = np.flatnonzero(hi > cv2.LUT(lo, _next_threshold(tuple(thresholds))))
    if len(q) == 0:
        return q
    lq, hq = lo.ravel()[q], hi.ravel()[q]
    n1 = R * (W + 1)
    parts = []
    for ti, t in enumerate(thresholds):
        sel = q[(lq <= t) & (hq > t)]
        parts.append(sel + ti * n1 if ti else sel)
    return np.concatenate(parts)


def _near(a: np.ndarray, b: np.ndarray, p: DetectorParams) -> np.ndarray:
    """A necessary condition for two bars (or two gaps) of widths a, b to be in
    one window that passes the width test of :func:`_scan`.

    There each width w is within t = max(abs_tol, width_tol * mean) of the
    mean, so |a - b| <= 2 t; and mean <= min(a, b) + t bounds the mean, so
    t <= max(abs_tol, width_tol * max(x + abs_tol, x / (1 - width_tol)))
    with x = min(a, b).  A little slack covers float32 rounding."""
    x = np.minimum(a, b)
    m = np.maximum(x + p.abs_tol_px, x * (1.0 / (1.0 - p.width_tol)))
    t = np.maximum(p.abs_tol_px, p.width_tol * m)
    return np.abs(a - b) <= 2.002 * t + 1e-3


def _scan(tr: np.ndarray, W: int, p: DetectorParams):
    """Bar-pattern candidates among the runs of a stack of binary rows, given
    by their transitions ``tr`` (:func:`_transitions`, rows W + 1 apart).

    Returns (row index in the stack, first bar start, last bar end
    (exclusive), bar centres (M, 5)) or None."""
    if len(tr) < 10:
        return None
    st, en = tr[0::2], tr[1::2]
    r = st // (W + 1)
    s = st - r * (W + 1)                 # column of a run's first ink pixel
    e = en - r * (W + 1)                 # column after its last
    n = len(s)
    # every window of five consecutive runs: first the windows on one row
    # whose span could hold nine modules of at least min_module_px (the
    # span is the bars' and gaps' sum, a whole number), then the full test
    span = e[4:] - s[:-4]
    ok = (span >= math.ceil(9.0 * p.min_module_px - 1e-4)) & (r[:-4] == r[4:])
    bw = (e - s).astype(np.float32)
    gp = (s[1:] - e[:-1]).astype(np.float32)
    if p.width_tol < 0.9:
        # and whose neighbouring bars (gaps) are close enough in width: in a
        # window that passes, any two differ by at most twice the tolerance,
        # which is at most _pair_tol of the narrower one
        pb = _near(bw[1:], bw[:-1], p)
        pg = _near(gp[1:], gp[:-1], p)
        ok &= pb[:-3] & pb[1:-2] & pb[2:-1] & pb[3:] & pg[:-2] & pg[1:-1] & pg[2:]
    k = np.flatnonzero(ok)
    if len(k) == 0:
        return None
    bs = np.stack([bw[k + i] for i in range(5)])
    gs = np.stack([gp[k + i] for i in range(4)])
    bmax, bmin, bsum = bs.max(0), bs.min(0), bs.sum(0)
    gmax, gmin, gsum = gs.max(0), gs.min(0), gs.sum(0)
    mb, mg = bsum / 5.0, gsum / 4.0
    tb = np.maximum(p.abs_tol_px, p.width_tol * mb)
    tg = np.maximum(p.abs_tol_px, p.width_tol * mg)
    m = (bsum + gsum) / 9.0
    ok = (bmax - mb <= tb) & (mb - bmin <= tb) & (gmax - mg <= tg) & (mg - gmin <= tg)
    ok &= (mb <= 2.0 * mg) & (mg <= 2.0 * mb) & (m >= p.min_module_px) & (m <= p.max_module_px)
    sel = np.flatnonzero(ok)
    if len(sel) == 0:
        return None
    k = k[sel]
    mg = mg[sel]
    S0, E4 = s[k], e[k + 4]
    # light on both sides, at least half a module, not cut by the image edge
    km = np.maximum(k - 1, 0)
    left = np.where((k > 0) & (r[km] == r[k]), S0 - e[km], S0)
    kr = np.minimum(k + 5, n - 1)
    right = np.where((k + 5 < n) & (r[kr] == r[k]), s[kr] - E4, W - E4)
    ok = (S0 > 0) & (E4 < W) & (left >= 0.5 * mg) & (right >= 0.5 * mg)
    if not ok.any():
        return None
    k = k[ok]
    idx = k[:, None] + np.arange(5)[None, :]
    centres = 0.5 * (s[idx] + e[idx] - 1).astype(np.float32)
    return r[k], s[k], e[k + 4], centres


def _candidates(gray: np.ndarray, p: DetectorParams):
    """Row candidates of all thresholds: (row, x0, x1, bar centres, threshold index)."""
    # Closing the binary image (ink as foreground) with a vertical element is
    # the same, at every threshold, as binarising the grey-level *opening*
    # with that element: do it once for all thresholds.
    g = cv2.morphologyEx(gray, cv2.MORPH_OPEN, _CLOSE_KERNEL) if p.close else gray
    rows = np.ascontiguousarray(g[::p.row_step])
    R, W = rows.shape
    res = _scan(_transitions(rows, p.thresholds), W, p)    # all thresholds in one scan
    if res is None:
        return None
    rr, x0, x1, cen = res
    ti = rr // R
    rr = (rr - ti * R) * p.row_step                 # image row
    # cheap per-candidate test on the grey image before grouping: contrast
    # between bars and gaps on its row, and light two modules left of the
    # first bar (the left quiet zone) and in the gap before the code
    m = (x1 - x0).astype(np.float32) / 9.0
    gap = 0.5 * (cen[:, 1:] + cen[:, :-1])
    rows_i = rr[:, None]
    bars_v = gray[rows_i, np.rint(cen).astype(np.int64)].astype(np.float32)
    gaps_v = gray[rows_i, np.rint(gap).astype(np.int64)].astype(np.float32)
    black, white = np.add.reduce(bars_v, axis=1) / 5, np.add.reduce(gaps_v, axis=1) / 4    # the means
    T = 0.5 * (black + white)
    side = np.stack([x0 - 0.5 - 1.5 * m, x0 - 0.5 - m, x0 - 0.5 - 0.5 * m, x1 - 0.5 + 0.5 * m], 1)
    side_i = np.clip(np.rint(side).astype(np.int64), 0, W - 1)
    side_v = gray[rows_i, side_i].astype(np.float32)
    ok = (white - black >= p.min_contrast) & (side_v.min(1) > T) & (side[:, 0] >= 0)
    ok &= (bars_v.max(axis=1) - bars_v.min(axis=1) <= 0.45 * (white - black))
    if not ok.any():
        return None
    return rr[ok], x0[ok], x1[ok], cen[ok], ti[ok]


# -------------------------------------------------------------- verification
#: Why candidate groups were rejected (counts), when ``STATS`` is not None:
#: set ``detector.STATS = collections.Counter()`` to collect them.
STATS = None


def _reject(reason: str) -> None:
    if STATS is not None:
        STATS[reason] += 1
    return None


def _sample(gray: np.ndarray, vs, us) -> np.ndarray:
    """Grey levels (float32) at fractional points, nearest pixel; NaN outside.
    ``vs`` and ``us`` broadcast (e.g. one row per column of ``us``)."""
    H, W = gray.shape
    vi = np.rint(vs).astype(np.int64)
    ui = np.rint(us).astype(np.int64)
    if vi.min() >= 0 and vi.max() < H and ui.min() >= 0 and ui.max() < W:
        return gray[vi, ui].astype(np.float32)
    vi, ui = np.broadcast_arrays(vi, ui)
    inside = (vi >= 0) & (vi < H) & (ui >= 0) & (ui < W)
    out = np.full(vi.shape, np.nan, np.float32)
    out[inside] = gray[vi[inside], ui[inside]]
    return out


def _median_rows(x: np.ndarray) -> np.ndarray:
    """``np.median(x, axis=1)`` for NaN-free x, the same numbers, cheaper."""
    n = x.shape[1]
    k = n // 2
    if n % 2:
        return np.partition(x, k, axis=1)[:, k]
    return np.add.reduce(np.partition(x, (k - 1, k), axis=1)[:, k - 1:k + 1], axis=1) / 2


def _med(x: np.ndarray) -> float:
    """Median (upper for even sizes), cheaper than np.median on small arrays."""
    x = x.ravel()
    k = len(x) // 2
    return float(np.partition(x, k)[k])


def _light(vals: np.ndarray, T: float, frac: float) -> bool:
    """All samples in the image and at least ``frac`` of them light, per row of ``vals``."""
    if np.isnan(vals).any():
        return False
    return _light_rows(vals > T, frac)


def _light_rows(light: np.ndarray, frac: float) -> bool:
    """At least ``frac`` of every row True (``np.mean(light, axis=-1) >= frac``,
    the same numbers: the count of Trues over the row's length)."""
    return bool((np.count_nonzero(light, axis=-1) / light.shape[-1] >= frac).all())


def _crossing(prof: np.ndarray, i0: int, T: float) -> tuple[float, float] | None:
    """Sub-pixel ends of the dark run (prof < T) through index i0."""
    if prof[i0] >= T:
        for di in (1, -1, 2, -2):        # the scan row may sit on a noisy pixel
            j = i0 + di
            if 0 <= j < len(prof) and prof[j] < T:
                i0 = j
                break
        else:
            return None
    light = prof >= T
    up = np.flatnonzero(light[:i0])
    dn = np.flatnonzero(light[i0 + 1:])
    if len(up) == 0 or len(dn) == 0:
        return None                      # the bar runs off the image or the reach
    a = up[-1]                           # last light sample above
    b = i0 + 1 + dn[0]                   # first light sample below
    pa, pa1 = prof[a], prof[a + 1]
    pb, pb1 = prof[b - 1], prof[b]
    return a + (pa - T) / max(pa - pa1, 1e-6), (b - 1) + (T - pb) / max(pb1 - pb, 1e-6)


_BAR_X = np.array([0.5, 2.5, 4.5, 6.5, 8.5])     # bar centres, modules from bar 1's left edge
_GAP_X = _BAR_X[:4] + 1.0                          # the four gaps' centres
_ONES5 = np.ones(5)
# where _verify samples, in modules from the first bar's left edge: bars,
# gaps, left quiet zone, the gap before the code, the code, the right quiet zone
_ROW_OFFS = np.array([0.5, 2.5, 4.5, 6.5, 8.5, 1.5, 3.5, 5.5, 7.5,
                      -0.5, 0.5 - L.LEFT_QUIET_MODULES, -0.5 * L.LEFT_QUIET_MODULES, L.CODE_GAP_CENTRE_MODULES,
                      L.CODE_CENTRE_MODULES, L.RIGHT_QUIET_CENTRE_MODULES])
_GAP_FR = np.linspace(0.15, 0.85, 9)
_GAP_OFFS = np.array([1.5, 3.5, 5.5, 7.5, -0.5, 0.5 - L.LEFT_QUIET_MODULES, L.CODE_GAP_CENTRE_MODULES,
                      L.RIGHT_QUIET_CENTRE_MODULES])
_MARGIN_OFFS = np.concatenate([np.arange(9) + 0.5, [L.CODE_CENTRE_MODULES]])
_SHEET_RIGHT_MODULES = (L.SHEET_W_M - L.QUIET_LEFT_M) / L.MODULE_M     # the sheet's right edge, 12.85
_CODE_FR = (np.arange(L.CODE_BITS)[:, None] + np.array([0.28, 0.5, 0.72])[None, :]).ravel() / L.CODE_BITS


def _bar_ends_local(gray: np.ndarray, vs: np.ndarray, a: np.ndarray, b: float, v0: float, m: float, i0: int,
                    tops: np.ndarray, bots: np.ndarray) -> bool:
    """Bar ends (indices into ``vs``, written to ``tops``/``bots``) where each
    bar's darkness against the paper of its neighbouring gaps, row by row,
    falls to half its median: robust to light that varies along the bars."""
    xs = a[:, None] + b * (vs[None, :] - v0)
    prof = _sample(gray, vs, xs)
    gx = 0.5 * (xs[:-1] + xs[1:])                       # the four gaps' centre lines
    gap = _sample(gray, vs, gx)
    if np.isnan(prof).any() or np.isnan(gap).any():
        return False
    if m >= 3.0:
        prof = (prof + _sample(gray, vs, xs - 1) + _sample(gray, vs, xs + 1)) / 3.0
    paper = np.maximum(gap[np.r_[0, 0:4]], gap[np.r_[0:4, 3]])     # the lighter neighbour of each bar
    dark = paper - prof                                 # > 0 on a bar, about 0 on the margins above and below
    k = max(1, int(round(0.5 * m)))
    if k > 1:
        dark = cv2.blur(dark.astype(np.float32), (k, 1))                 # along the bar (columns of this array)
    for i in range(5):
        c = float(np.percentile(dark[i], 92))        # the bar's darkness (it spans over a tenth of the reach)
        if not c > 0:
            return False
        ext = _crossing(-dark[i], i0, -0.5 * c)
        if ext is None:
            return False
        tops[i], bots[i] = ext
    return True


def _strip(gray: np.ndarray, vv: np.ndarray, uu: np.ndarray, half: float) -> np.ndarray:
    """Grey levels along rows ``vv`` at columns ``uu``, each the mean of three
    samples ``half`` px apart along the row (NaN outside the image)."""
    if half < 1.0:
        return _sample(gray, vv, uu)
    return (_sample(gray, vv, uu - half) + _sample(gray, vv, uu) + _sample(gray, vv, uu + half)) / 3.0


def _code_paper(gray: np.ndarray, vv: np.ndarray, at: Callable, m: float):
    """The levels beside the code column on rows ``vv``: the paper of the gap
    before it and of the right quiet zone, that paper interpolated to the
    column's centre, and the ink of the fifth bar; None if any is outside
    the image.  ``at(X)``: the columns of label position X on those rows."""
    half = 0.25 * m
    paper_l = _strip(gray, vv, at(L.CODE_GAP_CENTRE_MODULES), half)
    paper_r = _strip(gray, vv, at(L.RIGHT_QUIET_CENTRE_MODULES), half)
    ink = _strip(gray, vv, at(8.5), half)
    if np.isnan(paper_l).any() or np.isnan(paper_r).any() or np.isnan(ink).any():
        return None
    w = (L.CODE_CENTRE_MODULES - L.CODE_GAP_CENTRE_MODULES) / (L.RIGHT_QUIET_CENTRE_MODULES - L.CODE_GAP_CENTRE_MODULES)
    return paper_l, paper_r, (1.0 - w) * paper_l + w * paper_r, ink


def _code_local(gray: np.ndarray, vv: np.ndarray, at: Callable, means: np.ndarray, m: float,
                p: DetectorParams) -> np.ndarray | None:
    """The robust mode's reading of the code (a highlight, a shadow, light
    that varies across the sheet): each sample against the paper *at the code
    column* on its own row, interpolated between the paper on either side of
    the column (the gap before it and the right quiet zone; glare and shadows
    vary smoothly across the sheet, not within a module), and the ink's depth
    below the paper beside the fifth bar on that row.  Every sample must be
    clearly ink or clearly paper, the three of a square alike; else None
    (rejected).  Returns the (bits, 3) darkness of the samples."""
    levels = _code_paper(gray, vv, at, m)
    if levels is None:
        return _reject("code ambiguous")
    paper_l, paper_r, paper, ink = levels
    depth = paper_l - ink                       # how far below the paper the ink lies, on the row
    # ... and over the sheet: a highlight that falls off steeply lifts the fifth bar's ink more than the
    # paper beside it (so the row's depth is too small there), a shadow lowers both together (so the
    # sheet's is too large): read with both, a sample's call made by their mean, and refused where
    # either is not sure or the two clearly disagree
    # either is not sure or the two clearly disagree; a row whose bar the highlight has drowned (its depth
    # below the least contrast read) by the sheet's depth alone
    depth_all = float(np.median(depth))
    if depth_all < p.min_contrast:
        return _reject("code saturated")         # saturated, or no ink beside the code
    r_all = (paper - means) / depth_all         # about 0 on paper, about 1 on ink
    has_row = depth >= p.min_contrast
    r_row = np.where(has_row, (paper - means) / np.maximum(depth, 1.0), r_all)
    r = 0.5 * (r_row + r_all)
    sure = np.abs(r - 0.5) >= p.local_margin
    if ((r_row - 0.5) * (r_all - 0.5) < -p.local_margin ** 2).any():
        return _reject("code disagree")
    # light that changes steeply along the column (a small highlight, an edge) is not known between the two
    # sides: refused where the paper beside it changes by more than ``light_step`` of the depth from one
    # square's middle to the next's, or across one square (its edge samples, 0.44 of a square apart)
    pq = paper.reshape(L.CODE_BITS, 3)
    if (np.abs(np.diff(pq[:, 1])).max() > p.light_step * depth_all
            or np.abs(pq[:, 2] - pq[:, 0]).max() > p.light_step * depth_all):
        return _reject("code lit steeply")
    # the paper of either side alone must not tell otherwise by more than a little: a square as light as
    # the paper on one side and darker than the other's is either a highlight falling off across the
    # column or something grey in front of the sheet (an occluder across the code and the quiet zone),
    # which the sheet's own levels cannot tell apart
    mid = slice(1, None, 3)                      # each square's middle sample, which decides it (below)
    for side in (paper_l, paper_r):
        r_side = (side[mid] - means[mid]) / depth_all
        if ((r[mid] > 0.5) != (r_side > 0.5)).any() or (np.abs(r_side - 0.5) < p.side_margin).any():
            return _reject("code sides disagree")
    dark = (r > 0.5).reshape(L.CODE_BITS, 3)
    sure = sure.reshape(L.CODE_BITS, 3)
    # each square by its middle sample, which must be sure; the samples near its edges (blur reaches them
    # first) may be unsure but must lie on the same side of half way, which a code column read out of
    # place (a square's edge between its samples) would not
    if not sure[:, 1].all():
        return _reject("code ambiguous")
    if (dark != dark[:, 1:2]).any():
        return _reject("code misaligned")
    dark = np.repeat(dark[:, 1:2], 3, axis=1)
    return dark


def _sides_agree(gray: np.ndarray, vv: np.ndarray, at: Callable, means: np.ndarray, dark: np.ndarray,
                 m: float, margin: float) -> bool:
    """The robust mode's check of a code read at one threshold, or read in
    the top-hat look (``dark``: the five squares, ``means``: its 15 samples
    at rows ``vv`` of the frame itself): no square's middle may be called
    otherwise, by more than ``margin`` of the depth past half way, against
    the paper interpolated across the column on its row (between the gap
    before it and the right quiet zone) and the ink's depth below that paper
    beside the fifth bar.  A highlight on a black square lifts it above the
    threshold, and the paper beside it as much again."""
    levels = _code_paper(gray, vv, at, m)
    if levels is None:
        return True        # (not reached: the robust mode keeps the right quiet zone in the frame)
    mid = slice(1, None, 3)                              # each square's middle sample
    paper_l, _, paper, ink = (x[mid] for x in levels)
    depth = max(float(np.median(paper_l - ink)), 1.0)
    r = (paper - means[mid]) / depth                     # about 0 on paper, 1 on ink
    dark = np.asarray(dark, bool)
    return not ((~dark & (r > 0.5 + margin)) | (dark & (r < 0.5 - margin))).any()


def _patch_means(gray: np.ndarray, vi: np.ndarray, ui: np.ndarray, hh: int, hw: int) -> np.ndarray:
    """Means of the (2 hh + 1) x (2 hw + 1) patches centred at pixels (vi, ui),
    inside the image, from the integral image of their bounding box."""
    if hw == 0 and hh == 0:
        return gray[vi, ui].astype(np.float32)
    ry, rx = vi.min() - hh, ui.min() - hw
    ii = cv2.integral(gray[ry:vi.max() + hh + 1, rx:ui.max() + hw + 1])
    y0, y1, x0_, x1_ = vi - hh - ry, vi + hh + 1 - ry, ui - hw - rx, ui + hw + 1 - rx
    sums = ii[y1, x1_] - ii[y0, x1_] - ii[y1, x0_] + ii[y0, x0_]
    return sums / float((2 * hh + 1) * (2 * hw + 1))


def _quiet_light(light: np.ndarray) -> bool:
    """The quiet zones' test: (6, rows) lightness at ``_ROW_OFFS[9:]``, the
    left quiet zone and the gap before the code at 70 % of the rows, the
    right quiet zone too (the code between them may be anything)."""
    return _light_rows(light[:4], 0.7) and _light_rows(light[5], 0.7)


def _flat_level(flat: np.ndarray, rr: np.ndarray, cols: np.ndarray, p: DetectorParams):
    """The flat-fielded frame's samples at ``_ROW_OFFS`` (columns ``cols`` on
    rows ``rr``) and the mid level between its bars and gaps there, or None
    where they are not apart by ``min_contrast``."""
    vals = _sample(flat, rr, cols)
    if np.isnan(vals).any():
        return None
    black, white = _med(vals[:5]), _med(vals[5:9])
    return (0.5 * (black + white), vals) if white - black >= p.min_contrast else None


_GAP_W = (_GAP_X - _GAP_X.mean()) / float(((_GAP_X - _GAP_X.mean()) ** 2).sum())   # least-squares slope weights


def _code_like_bars(gray: np.ndarray, vv: np.ndarray, at: Callable, means: np.ndarray, dark: np.ndarray,
                    m: float, cell: float, p: DetectorParams) -> bool:
    """The robust mode's last look at a code read (``dark``: the five squares,
    ``means``: its 15 samples at rows ``vv``): a white square must be about as
    light as the label's own paper between the bars on the same row, the
    least lit of the four gaps against the least lit of the five bars, at
    least ``white_min`` of the way from that ink to that paper.  Something
    grey in front of the code column and both its sides (a box's corner, a
    wall's edge) looks like paper to the code's own neighbours, and every
    square it hides then reads white: the label standard has no check bits,
    so one lost black square is another valid code.  And a large square
    called white must be white at its four corners too (0.5 to 0.6 of the
    way, as its middle is as light as that paper or less): a small highlight
    on a black square lights its middle only.  ``at(X,
    rows=vv)``: the columns of label position X on those rows.  False (and
    the reason counted) if not."""
    white = ~np.asarray(dark, bool)
    if not white.any():
        return True
    half = 0.25 * m
    gaps = np.array([_strip(gray, vv, at(x), half) for x in _GAP_X])       # (4, rows)
    # light falling across the sheet towards the code: the gaps' trend along each row, carried to the code
    slope = _GAP_W @ gaps
    trend = gaps.mean(axis=0) + slope * (L.CODE_CENTRE_MODULES - _GAP_X.mean())
    paper = np.minimum(gaps.min(axis=0), trend)
    ink = np.min([_strip(gray, vv, at(x), half) for x in _BAR_X], axis=0)
    if np.isnan(paper).any() or np.isnan(ink).any():
        _reject("edge")
        return False
    mid = slice(1, None, 3)
    rel = (means[mid] - ink[mid]) / np.maximum(paper[mid] - ink[mid], 1.0)
    if (rel[white] < p.white_min).any():
        _reject("code darker than the bars' paper")
        return False
    if cell >= 8.0:
        sq = L.CODE_SQUARE_M / L.MODULE_M * m
        vm, pm, im = vv[mid], paper[mid], ink[mid]
        for dv in (-0.3 * cell, 0.3 * cell):
            for du in (-0.35 * sq, 0.35 * sq):
                c = _sample(gray, vm + dv, at(L.CODE_CENTRE_MODULES, vm + dv) + du)
                r = (c - im) / np.maximum(pm - im, 1.0)
                if (white & ~(r >= np.maximum(0.5, 0.6 * np.minimum(rel, 1.0)))).any():
                    _reject("code square spotted")
                    return False
    return True


def _refine_ends(gray: np.ndarray, vs: np.ndarray, a: np.ndarray, b: float, v0: float, m: float,
                 tops: np.ndarray, bots: np.ndarray) -> None:
    """The robust mode's bar ends (``tops``, ``bots``: rows, refined in place):
    each end where the bar's profile along its centre line crosses half way
    between the bar's middle and the margin beyond that end (not the
    threshold between bars and gaps, which a blur wider than a bar moves).
    An end whose levels are not clearly apart, or whose crossing is not
    within a tenth of the bar's height of the first, stays."""
    lo = vs[0]
    for i in range(5):
        t, bt = tops[i], bots[i]
        h = bt - t
        if h < 8.0:
            continue
        span = np.arange(math.floor(t - 0.14 * h), math.ceil(bt + 0.14 * h) + 1, dtype=np.float64)
        if span[0] < lo or span[-1] > vs[-1]:
            continue
        xs = a[i] + b * (span - v0)
        prof = _sample(gray, span, xs)
        if m >= 3.0:
            prof = (prof + _sample(gray, span, xs - 1) + _sample(gray, span, xs + 1)) / 3.0
        if np.isnan(prof).any():
            continue
        rel = span - t
        inner = float(np.median(prof[(rel > 0.3 * h) & (rel < 0.7 * h)]))
        for end, sign in ((t, -1.0), (bt, 1.0)):
            d = sign * (span - end)                  # distance beyond this end, px
            outer = prof[(d > 0.07 * h) & (d <= 0.14 * h)]
            if len(outer) == 0:
                continue
            outer_v = float(np.median(outer))
            if outer_v - inner < 12.0:
                continue
            T = 0.5 * (inner + outer_v)
            # walk from inside the bar out over this end to the first sample at least T
            k0 = int(np.argmin(np.abs(d + 0.1 * h)))
            step = 1 if sign > 0 else -1
            k = k0
            while 0 <= k < len(span) and prof[k] < T and d[k] <= 0.14 * h:
                k += step
            if not (0 <= k < len(span)) or prof[k] < T:
                continue
            j = k - step                              # the last sample below T
            frac = (T - prof[j]) / max(prof[k] - prof[j], 1e-6)
            new = span[j] + step * frac
            if abs(new - end) <= 0.1 * h:
                if sign < 0:
                    tops[i] = new
                else:
                    bots[i] = new


_END_BAR_X = _BAR_X
_END_GAP_X = np.append(_GAP_X, L.CODE_GAP_CENTRE_MODULES)


def _end_levels(gray: np.ndarray, col_at: Callable, f: float, gap_x: np.ndarray):
    """The five bars' ink and the paper at ``gap_x`` (modules), at the fraction
    ``f`` of the bars' height; None if any sample is outside the image."""
    vb, ub = col_at(_END_BAR_X, f)
    vg, ug = col_at(gap_x, f)
    ink, paper = _sample(gray, vb, ub), _sample(gray, vg, ug)
    if np.isnan(ink).any() or np.isnan(paper).any():
        return None
    return ink, paper


def _margins_local(gray: np.ndarray, margins: np.ndarray, col_at: Callable, p: DetectorParams) -> bool:
    """The sheet's margins above and below the bars (``margins``: (2, n)
    samples at ``_MARGIN_OFFS``) against local levels: each must be lighter
    than its column's ink by at least ``0.5 + paper_margin`` of the depth
    from the paper to the ink just inside that end (the bars and gaps at a
    tenth of the bars' height from it, interpolated to the column), at 80 %
    of the columns of each end."""
    if np.isnan(margins).any():
        return False
    for e, f in enumerate((0.1, 0.9)):
        levels = _end_levels(gray, col_at, f, _END_GAP_X)
        if levels is None:
            return False
        ink, paper = levels
        ink_c = np.interp(_MARGIN_OFFS, _END_BAR_X, ink)
        paper_c = np.interp(_MARGIN_OFFS, _END_GAP_X, paper)
        depth = paper_c - ink_c
        if depth.min() < p.min_contrast:
            return False
        if not _light_rows(margins[e] > ink_c + (0.5 + p.paper_margin) * depth, 0.8):
            return False
    return True


def _margins_like_gaps(gray: np.ndarray, margins: np.ndarray, col_at: Callable, oblique: bool = False) -> bool:
    """The robust mode's look at the sheet's margins above and below the bars
    (``margins``: (2, n) samples at ``_MARGIN_OFFS``): beyond each gap's end
    the margin is the same paper as the gap, so no darker than the gap just
    inside that end (at a tenth of the bars' height) by more than a fifth of
    the depth from that paper to the bars' ink there, in the median of the
    four gaps.  Bars that end on the edge of something grey in front of the
    label (a box's top, a wall) have their gaps end there too: cut short,
    the code column would be read squeezed into the part that shows.  And,
    for a sheet seen more than 45 degrees off its normal (``oblique``: on a
    box, its other side, since every box shows one within 45; a lone sheet
    seen so obliquely is checked too), the two ends
    alike: blur greys gaps narrower than itself below the paper of the wide
    margins by about as much at both ends, so how much lighter than its gaps
    a margin is may differ between the top and the bottom by at most
    ``_ENDS_ALIKE`` of the depth (the side of a box seen 73 degrees off, its
    lower half behind a grey wall, passed the first test below gaps 2.4 px
    wide).  Not for the sheets seen more head-on: at low contrast that
    difference scatters more than that, and they are read whole."""
    excess = []
    for e, f in enumerate((0.1, 0.9)):
        levels = _end_levels(gray, col_at, f, _GAP_X)
        if levels is None:
            return False
        ink, gap = levels
        depth = max(float(np.median(gap)) - float(np.median(ink)), 1.0)
        over = float(np.median(margins[e, 1:8:2] - gap))
        if -over > 0.2 * depth:
            return False
        excess.append(over / depth)
    return not oblique or abs(excess[0] - excess[1]) <= _ENDS_ALIKE


_ENDS_ALIKE = 0.3
_COS_45 = math.cos(math.radians(45.0))


def _lit_unevenly(per_bar: np.ndarray, per_gap: np.ndarray) -> bool:
    """Bars and gaps whose levels differ from one to the next as light does
    across a sheet (a highlight, a shadow's edge), not as different inks do:
    every bar clearly darker than both its neighbouring gaps, by at least
    half the best such step."""
    left, right = per_gap[np.r_[0, 0:4]], per_gap[np.r_[0:4, 3]]
    step = np.minimum(left, right) - per_bar
    return bool(step.min() > 0.35 * step.max() and step.min() > 0)


def _fit_xmap(a: np.ndarray, m: float):
    """The row's map from label position X (modules from the first bar's left
    edge) to image column: a 1-D projective map u = (p X + q) / (r X + 1)
    fitted to the five bar centres ``a`` (perspective makes the far side's
    modules narrower; an affine extrapolation to the code would drift).
    None if the centres are not evenly spaced under any such map."""
    X = _BAR_X
    A = np.stack([X, _ONES5, -X * a], 1)
    try:
        sol = np.linalg.solve(A.T @ A, A.T @ a)
    except np.linalg.LinAlgError:
        return None
    pp, q, r = (float(v) for v in sol)
    # at most about 1:2 change of scale across the sheet (a very oblique,
    # very near label); beyond that the fit is noise: fall back to affine
    if not abs(r) * 13.0 < 0.4:
        pp, q, r = m, a[0] - 0.5 * m, 0.0
    fit = (pp * X + q) / (r * X + 1.0)
    if np.abs(fit - a).max() > max(1.0, 0.15 * m):
        return None

    def xmap(Xq):
        return (pp * Xq + q) / (r * Xq + 1.0)
    return xmap


def _verify(gray: np.ndarray, rows: np.ndarray, x0: np.ndarray, x1: np.ndarray, cen: np.ndarray,
            thr: np.ndarray, p: DetectorParams, flat: np.ndarray | None = None,
            raw: np.ndarray | None = None) -> Detection | None:
    """Verify one group of row candidates (``rows`` ascending, as :func:`detect`
    gives them) on the grey image; see the module docstring.

    Means and sums are numpy's own reductions (``np.add.reduce``, what
    ``mean`` and ``sum`` call), without the wrappers' overhead."""
    H, W = gray.shape
    # keep the candidates that agree with the group's median position
    mx0, mx1 = _med(x0), _med(x1)
    m_est = (mx1 - mx0) / 9.0
    keep = (np.abs(x0 - mx0) <= max(1.0, 0.8 * m_est)) & (np.abs(x1 - mx1) <= max(1.0, 0.8 * m_est))
    if not keep.all():
        rows, cen, thr = rows[keep], cen[keep], thr[keep]
    n_thr = int(np.count_nonzero(np.bincount(thr)))
    if n_thr < p.min_thresholds:
        return _reject("thresholds")
    v0 = _med(rows)
    # bar centre lines: x_i(v) = a_i + b (v - v0), one slope for all bars
    nr = len(rows)
    dv = rows.astype(np.float64) - v0
    a = (np.add.reduce(cen, axis=0) / nr).astype(np.float64)
    b = 0.0
    dvm = np.add.reduce(dv) / nr
    dc = dv - dvm
    var = float(np.add.reduce(dc ** 2))
    if var > 0 and rows[-1] - rows[0] >= 6:
        b = float(np.add.reduce((cen - a[None, :]) * dc[:, None], axis=None) / (5.0 * var))
        a = a - b * dvm
    m = (a[4] - a[0]) / 8.0                       # mean module width in pixels
    if not (p.min_module_px <= m <= p.max_module_px):
        return _reject("module")
    xmap = _fit_xmap(a, m)
    if xmap is None:
        return _reject("spacing")

    # grey levels at the group's rows: bars, gaps, then the columns beside
    # the bars (left quiet zone, the gap before the code, the code, the right
    # quiet zone), in modules from the first bar's left edge
    rr = rows[np.concatenate(([True], rows[1:] != rows[:-1]))].astype(np.float64)    # np.unique: sorted
    cols = xmap(_ROW_OFFS)[:, None] + b * (rr[None, :] - v0)
    vals = _sample(gray, rr, cols)
    if np.isnan(vals).any():
        return _reject("edge")
    black, white = _med(vals[:5]), _med(vals[5:9])
    contrast = white - black
    if contrast < p.min_contrast:
        return _reject("contrast")
    T = 0.5 * (black + white)
    # the same ink in every bar, the same paper in every gap
    per_bar, per_gap = _median_rows(vals[:5]), _median_rows(vals[5:9])
    local = False
    second = False            # a check passed on local levels only (the robust mode's second chance)
    if per_bar.max() - per_bar.min() > 0.3 * contrast or per_gap.max() - per_gap.min() > 0.3 * contrast:
        if not (p.robust and _lit_unevenly(per_bar, per_gap)):
            return _reject("uneven")
        local = True          # a highlight or a shadow across the sheet: read the code against local levels
    light = vals[9:15] > T                       # no NaN here
    T_flat = None
    if not _quiet_light(light):
        # the robust mode's second chance: a highlight on the bars lifts their levels above the quiet zones'
        # beside them; the flat-fielded frame (each pixel over its neighbourhood's mean) keeps a sixth bar
        # dark and the paper light
        levels = _flat_level(flat, rr, cols, p) if p.robust and flat is not None else None
        if levels is None or not _quiet_light(levels[1][9:15] > levels[0]):
            return _reject("quiet")
        T_flat = levels[0]
        local = True
    code_dark = vals[13] < T
    if (code_dark.all() or not code_dark.any()) and not p.robust:
        # (the robust mode reads the code whole: a highlight or a shadow may leave the rows of only part of the
        # bars' height in the group, beside one or two squares of the code)
        return _reject("code 0/31")

    # bar ends, along each bar's centre line (3 columns averaged if wide enough)
    cos_min = math.cos(math.radians(p.max_view_deg))
    reach = int(math.ceil(0.65 * L.BAR_HEIGHT_MODULES * m / cos_min)) + 3
    va = int(round(v0))
    lo, hi = max(0, va - reach), min(H - 1, va + reach)
    vs = np.arange(lo, hi + 1, dtype=np.float64)
    xs_b = a[:, None] + b * (vs[None, :] - v0)
    prof = _sample(gray, vs, xs_b)
    if m >= 3.0:
        prof = (prof + _sample(gray, vs, xs_b - 1) + _sample(gray, vs, xs_b + 1)) / 3.0
    tops, bots = np.empty(5), np.empty(5)
    why = None
    for i in range(5):
        ext = _crossing(prof[i], va - lo, T)
        if ext is None:
            why = "bar ends"
            break
        tops[i], bots[i] = lo + ext[0], lo + ext[1]
    if why is None:
        hts = bots - tops
        h_med = _med(hts)
        if h_med < 4.0 or np.abs(hts - h_med).max() > 0.15 * h_med + 1.5:
            why = "bar heights"
    if why is not None:
        # the second chance: each bar against the paper beside it, row by row (a highlight lifts the
        # ink and the paper together; one global threshold cuts the bar there)
        if not p.robust or not _bar_ends_local(gray, vs, a, b, v0, m, va - lo, tops, bots):
            return _reject(why)
        tops += lo
        bots += lo
        hts = bots - tops
        h_med = _med(hts)
        if h_med < 4.0 or np.abs(hts - h_med).max() > 0.15 * h_med + 1.5:
            return _reject("bar heights")
        local = True
    if p.robust:
        # blur wider than a bar greys the bars' middles and the gaps, so the threshold between them is
        # too dark for the bars' ends, which run from the bar's own middle to the sheet's margin: each end
        # again, half way between those two levels
        _refine_ends(gray, vs, a, b, v0, m, tops, bots)
        hts = bots - tops
        h_med = _med(hts)
    ratio = h_med / m
    if ratio < 0.78 * L.BAR_HEIGHT_MODULES or ratio > 1.25 * L.BAR_HEIGHT_MODULES / cos_min:
        return _reject("aspect")
    # straight top and bottom lines (perspective keeps them straight)
    xs = a + b * (0.5 * (tops + bots) - v0)
    xm = np.add.reduce(xs) / 5
    dx = xs - xm
    sxx = float(np.add.reduce(dx * dx))
    st, sb = float(np.add.reduce(dx * tops) / sxx), float(np.add.reduce(dx * bots) / sxx)
    ct, cb = float(np.add.reduce(tops) / 5), float(np.add.reduce(bots) / 5)
    tol = 0.06 * h_med + 1.2
    res_t, res_b = ct + st * dx - tops, cb + sb * dx - bots
    if np.abs(res_t).max() > tol or np.abs(res_b).max() > tol:
        return _reject("bar lines")

    def top_at(x):
        return ct + st * (x - xm)

    def bot_at(x):
        return cb + sb * (x - xm)

    def col_at(off_modules, frac):
        """Points at ``off_modules`` from bar 1's left edge, at fractions of the bars' height."""
        x = xmap(np.asarray(off_modules, float))
        t, bt = top_at(x), bot_at(x)
        v = t + np.multiply.outer(frac, bt - t) if np.ndim(frac) else t + frac * (bt - t)
        return v, x + b * (v - v0)

    # white gaps between the bars (inner 70 %), the quiet zone left, the gap
    # before the code and the quiet zone right, all the way down
    v, u = col_at(_GAP_OFFS, _GAP_FR)             # (9, 8)
    g = _sample(gray, v, u).T
    gaps_light = _light(g[:4], T, 0.85)
    if not (gaps_light and _light(g[4:], T, 0.8)):
        # (the robust mode: as the quiet zones above, on the flat-fielded frame)
        if p.robust and flat is not None and T_flat is None:
            levels = _flat_level(flat, rr, cols, p)
            T_flat = None if levels is None else levels[0]
        if T_flat is None:
            return _reject("gaps" if not gaps_light else "quiet sides")
        gf = _sample(flat, v, u).T
        if not _light(gf[:4], T_flat, 0.85):
            return _reject("gaps")
        if not _light(gf[4:], T_flat, 0.8):
            return _reject("quiet sides")
        local = True
    # above and below the bars and the code: the sheet's margins, which must
    # look like paper (a bar cut short by an occluder ends on something else)
    qy = 0.5 * L.QUIET_Y_M / L.BAR_HEIGHT_M
    v, u = col_at(_MARGIN_OFFS, np.array([-qy, 1.0 + qy]))
    margins = _sample(gray, v, u)
    if not _light(margins, T + p.paper_margin * contrast, 0.8):
        # the robust mode's second chance (light that falls across the sheet, a highlight): each margin
        # sample against the ink and paper just inside the bars' ends at its own column and end
        if not p.robust or not _margins_local(gray, margins, col_at, p):
            return _reject("quiet top/bottom")
        second = True
    oblique = m * L.BAR_HEIGHT_MODULES < _COS_45 * h_med
    if raw is not None:
        v, u = col_at(_MARGIN_OFFS, np.array([-qy, 1.0 + qy]))
        if not _margins_like_gaps(raw, _sample(raw, v, u), col_at, oblique):
            return _reject("quiet top/bottom darker than the gaps")
    elif p.robust and not _margins_like_gaps(gray, margins, col_at, oblique):
        return _reject("quiet top/bottom darker than the gaps")

    # the code: five squares, three samples each, MSB at the top
    xc = float(xmap(L.CODE_CENTRE_MODULES))
    tc, bc = top_at(xc), bot_at(xc)
    cell = (bc - tc) / L.CODE_BITS
    hw = max(0, int(0.3 * L.CODE_SQUARE_M / L.MODULE_M * m))
    hh = max(0, int(0.08 * cell))
    vv = tc + _CODE_FR * (bc - tc)
    uu = xc + b * (vv - v0)
    vi, ui = np.rint(vv).astype(int), np.rint(uu).astype(int)
    if vi.min() - hh < 0 or vi.max() + hh >= H or ui.min() - hw < 0 or ui.max() + hw >= W:
        return _reject("edge")
    if p.robust:
        # the whole right quiet zone in the frame, to the sheet's edge: a code column at the frame's edge
        # is where a rectified frame's pixels come from furthest outside (or beyond) the lens's view
        ue = float(xmap(_SHEET_RIGHT_MODULES)) + b * (np.array([tc, bc]) - v0)
        if ue.max() > W - 1.0 or ue.min() < 0.0:
            return _reject("edge")
    means = _patch_means(gray, vi, ui, hh, hw).reshape(L.CODE_BITS, 3)
    dark = None
    if not local:
        if np.abs(means - T).min() < p.cell_margin * contrast:
            if not p.robust:
                return _reject("code ambiguous")  # a sample neither clearly black nor clearly white
            local = True
        else:
            dark = means < T
            if (dark.any(1) != dark.all(1)).any():
                if not p.robust:
                    return _reject("code misaligned")  # a square that is not uniform
                local = True
    def at(X, rows=vv):
        """The columns of label position X (modules) on the code's rows."""
        return xmap(X) + b * (rows - v0)

    if local:
        dark = _code_local(gray, vv, at, means.ravel(), m, p)
        if dark is None:
            return None
    if p.robust:
        # the code's checks on the image it was read on, or on the frame itself for the top-hat look
        # (``raw``), whose view turns anything wide and uniform into paper
        src, src_means = (gray, means.ravel()) if raw is None else (raw, _patch_means(raw, vi, ui, hh, hw))
        if p.cross_check and (raw is not None or not local) and not _sides_agree(src, vv, at, src_means, dark[:, 0],
                                                                                 m, p.local_margin):
            return _reject("code read against the paper beside it otherwise")
        if not _code_like_bars(src, vv, at, src_means, dark[:, 0], m, cell, p):
            return None
    code = L.bits_to_code(dark[:, 0])
    if not L.valid_code(code):
        return _reject("code invalid")

    uc = float(xmap(L.SHEET_CENTRE_MODULES))
    t_u, b_u = float(top_at(uc)), float(bot_at(uc))
    vc = 0.5 * (t_u + b_u)
    uc = uc + b * (vc - v0)
    return Detection(
        code=code, u=float(uc), v=vc, bar_height_px=b_u - t_u, bar_width_px=float(m),
        threshold_count=int(n_thr), top_v=t_u, bottom_v=b_u,
        cos_view=float(min(1.0, m * L.BAR_HEIGHT_MODULES / h_med)),
        skew=float((hts[4] - hts[0]) / h_med), contrast=contrast,
        bars_u=(float(xmap(0.0) + b * (vc - v0)), float(xmap(9.0) + b * (vc - v0))),
        ends_rms_px=float(math.sqrt(float(np.add.reduce(res_t * res_t) + np.add.reduce(res_b * res_b)) / 6.0)),
        local_levels=local or second)


def detect(gray: np.ndarray, params: DetectorParams | None = None) -> list[Detection]:
    """All labels found in a grayscale (H, W) uint8 image.

    In the robust mode the image is read again smoothed (``smooth_sigma``),
    which sensor noise and JPEG blocks break less, flat-fielded
    (``flat_sigma``), which glare and shadows break less, and as the ink's
    depth below the paper beside it (``tophat_px``), which a highlight breaks
    less (:func:`_second_looks`); the labels the first reading did not find
    are added, marked ``local_levels``, where no label was read already
    (:func:`_same_place`)."""
    p = params or DetectorParams()
    if gray.dtype != np.uint8 or gray.ndim != 2:
        raise ValueError(f"detect needs a 2-D uint8 image, got {gray.dtype} {gray.shape}")
    if not p.robust:
        return _detect(gray, p)
    flat = _flat(gray, p)
    out = _detect(gray, p, flat=flat)
    for img, verify_on, raw in _second_looks(gray, p, flat):
        have = {d.code for d in out}
        out = out + [dataclasses.replace(d, local_levels=True) for d in _detect(img, p, verify_on, flat, raw)
                     if d.code not in have and not any(_same_place(d, o) for o in out)]
    return out


def _same_place(d: Detection, o: Detection) -> bool:
    """Two readings of one sheet: centres within half the bars' span across
    and half their height up and down (a second look's other code for a
    label already read is a misreading, not another label)."""
    span = 0.5 * max(d.bars_u[1] - d.bars_u[0], o.bars_u[1] - o.bars_u[0])
    return abs(d.u - o.u) < span and abs(d.v - o.v) < 0.5 * max(d.bar_height_px, o.bar_height_px)


def _second_looks(gray: np.ndarray, p: DetectorParams, flat: np.ndarray | None):
    """The robust mode's other views of a frame, each with the image its
    candidates are verified on: smoothed (sensor noise, JPEG blocks), read as
    smoothed; then flat-fielded, each pixel over its neighbourhood's mean (a
    highlight, a shadow), which finds bars that light hides but would turn a
    dark square among dark surroundings light: its candidates are read on
    the frame itself.  Last, the ink's depth below the paper beside it (255
    minus a black top-hat along the rows, ``tophat_px`` wide): a highlight
    adds light to the ink and the paper alike, and this view takes it away,
    so bars and squares under it read as on an evenly lit sheet.  It also
    turns anything wide and uniform into paper, a grey box in front of the
    code squares included, so the checks that tell paper from something in
    front of the sheet (the margins against the gaps, the white squares
    against the bars' paper) are made on the frame itself (the third
    item, ``raw``)."""
    if p.smooth_sigma > 0:
        yield cv2.GaussianBlur(gray, (0, 0), p.smooth_sigma), None, None
    if flat is not None:
        yield flat, gray, None
    if p.tophat_px > 0:
        th = 255 - cv2.morphologyEx(gray, cv2.MORPH_BLACKHAT,
                                    cv2.getStructuringElement(cv2.MORPH_RECT, (int(p.tophat_px), 1)))
        yield th, th, gray


def _flat(gray: np.ndarray, p: DetectorParams) -> np.ndarray | None:
    """The frame flat-fielded: each pixel over its neighbourhood's mean (a
    Gaussian of ``flat_sigma``), scaled to 150 for the mean; None if off."""
    if not p.flat_sigma > 0:
        return None
    g = gray.astype(np.float32)
    mean = cv2.GaussianBlur(g, (0, 0), p.flat_sigma)
    return np.clip(g / np.maximum(mean, 8.0) * 150.0, 0, 255).astype(np.uint8)


def _detect(gray: np.ndarray, p: DetectorParams, verify_on: np.ndarray | None = None,
            flat: np.ndarray | None = None, raw: np.ndarray | None = None) -> list[Detection]:
    """The labels of one image; ``verify_on``: the candidates found in ``gray``
    are verified and read on this image instead (the frame itself)."""
    cand = _candidates(gray, p)
    if cand is None:
        return []
    rows, x0, x1, cen, thr = cand
    step = p.row_step
    # group the candidates: same centre column (within a fraction of a
    # module), then contiguous rows
    xc = 0.5 * (x0 + x1).astype(np.float32)
    mod = (x1 - x0).astype(np.float32) / 9.0
    o = np.argsort(xc, kind="stable")
    brk = np.diff(xc[o]) > np.maximum(1.5, 0.35 * mod[o[1:]])
    colgrp = np.empty(len(o), np.int64)
    colgrp[o] = np.concatenate([[0], np.cumsum(brk)])
    o = np.lexsort((rows, colgrp))
    # (the robust mode: rows a highlight breaks across the bars' middle, up to half their height, still join)
    gap_ok = np.maximum(3 * step, 0.5 * L.BAR_HEIGHT_MODULES * mod[o[1:]]) if p.robust else 3 * step
    brk = (np.diff(colgrp[o]) != 0) | (np.diff(rows[o]) > gap_ok)
    starts = np.concatenate([[0], np.nonzero(brk)[0] + 1])
    ends = np.concatenate([starts[1:], [len(o)]])
    # a label's bars are 8 modules tall (more when oblique): drop groups too short
    ro = rows[o]
    n_rows = (ro[ends - 1] - ro[starts]) // step + 1   # scan rows; sorted within a group
    m_mean = np.add.reduceat(mod[o], starts) / (ends - starts)
    big = np.nonzero(n_rows >= np.maximum(3.0, 0.3 * L.BAR_HEIGHT_MODULES * m_mean / step))[0]
    out: list[Detection] = []
    for g in big:
        sel = o[starts[g]:ends[g]]
        det = _verify(gray if verify_on is None else verify_on, rows[sel], x0[sel], x1[sel], cen[sel], thr[sel], p,
                      flat, raw)
        if det is not None:
            out.append(det)
    return _dedupe(out)


def _dedupe(dets: list[Detection]) -> list[Detection]:
    """One detection per label: groups split by a noisy row give the same
    label twice (same code, overlapping bars)."""
    dets = sorted(dets, key=lambda d: -d.threshold_count)
    out: list[Detection] = []
    for d in dets:
        if any(o.code == d.code and abs(o.u - d.u) < 0.5 * (o.bars_u[1] - o.bars_u[0])
               and abs(o.v - d.v) < 0.5 * o.bar_height_px for o in out):
            continue
        out.append(d)
    return out


# -------------------------------------------------------------------- geometry
def pixel_ray(K: L.CameraIntrinsics, u: float, v: float, tilt: float) -> tuple[float, float, float]:
    """Direction of pixel (u, v) in the camera's pan frame (forward, left, up),
    horizontal axes level, for a camera tilted ``tilt`` up (not normalised)."""
    left_c = -(u - K.cx)
    up_c = -(v - K.cy)
    if K.focal is not None and K.fy != K.fx:      # non-square pixels: rows in units of fx
        up_c *= K.fx / K.fy
    ct, st = math.cos(tilt), math.sin(tilt)
    return K.fx * ct - up_c * st, left_c, K.fx * st + up_c * ct


def elevation_tan(K: L.CameraIntrinsics, u: float, v: float, tilt: float) -> float:
    f, l, up = pixel_ray(K, u, v, tilt)
    return up / math.hypot(f, l)


def bearing(K: L.CameraIntrinsics, u: float, v: float, pan: float, tilt: float = 0.0) -> float:
    """Egocentric heading (radians CCW, 0 ahead) of pixel (u, v) for a camera
    panned ``pan`` (left positive) and tilted ``tilt``."""
    f, l, _ = pixel_ray(K, u, v, tilt)
    return wrap_angle(pan + math.atan2(l, f))


def label_distance(K: L.CameraIntrinsics, det: Detection, tilt: float, scale: float = 1.0) -> float:
    """Horizontal distance from the camera to the label's centre line, from
    the elevations of the bars' top and bottom at the label centre (exact for
    a vertical label with any tilt)."""
    tt = elevation_tan(K, det.u, det.top_v, tilt)
    tb = elevation_tan(K, det.u, det.bottom_v, tilt)
    if tt - tb <= 1e-9:
        return math.inf
    return L.BAR_HEIGHT_M * scale / (tt - tb)


@dataclass(frozen=True)
class RangeParams:
    """What Vision reports: the range limits and the fuzzy spreads."""

    max_range: float = 3.0            # a landmark is reported within this distance
    max_range_large: float = 8.0      # ... a large (scale >= large_scale) one within this
    large_scale: float = 1.5
    dist_spread0: float = 0.06        # support half-width of the distance: s0 + k d^2 / scale
    dist_spread_k: float = 0.035
    head_spread0: float = math.radians(2.5)    # support half-width of the heading: h0 + h1 d
    head_spread_k: float = math.radians(0.8)
    to_box_centre: bool = True        # report the box's centre (True) or the label's centre
    # a real camera's worse images widen the distance: a fraction of the distance added to the support's
    # half-width for the scatter of the bars' ends (per unit of bar height), for low contrast (below
    # contrast_ref grey levels) and for a label read against local levels (a highlight or shadow on it)
    quality_spread: bool = False
    ends_gain: float = 4.0
    contrast_ref: float = 60.0
    contrast_gain: float = 0.1
    local_spread: float = 0.02

    def limit(self, scale: float) -> float:
        return self.max_range_large if scale >= self.large_scale else self.max_range

    def quality_widening(self, det: "Detection") -> float:
        """The fraction of the distance added to the distance's spread for how poor the image is."""
        if not self.quality_spread:
            return 0.0
        w = self.ends_gain * det.ends_rms_px / max(det.bar_height_px, 1.0)
        w += self.contrast_gain * max(0.0, 1.0 - det.contrast / self.contrast_ref)
        w += self.local_spread if det.local_levels else 0.0
        return min(0.5, w)


@dataclass(frozen=True)
class Sighting:
    """A label seen: where the landmark is, egocentric, as fuzzy numbers."""

    code: int
    distance: Fuzzy            # metres, horizontal, from the camera's pan axis
    heading: Fuzzy             # radians CCW, 0 straight ahead of the robot body
    range_m: float             # the crisp estimates
    heading_rad: float
    detection: Detection = field(compare=False)


def locate(det: Detection, K: L.CameraIntrinsics, pan: float, tilt: float, scale: float = 1.0,
           rp: RangeParams | None = None) -> tuple[float, float]:
    """Crisp (distance, heading) of the landmark of a detection."""
    rp = rp or RangeParams()
    d = label_distance(K, det, tilt, scale)
    hd = bearing(K, det.u, det.v, pan, tilt)
    if rp.to_box_centre and math.isfinite(d):
        # the box's centre is half a side behind the label, along the label's
        # normal: foreshortening gives the angle, the bars' heights its side
        off = box_half_side(scale)
        c = det.cos_view
        s = math.sqrt(max(0.0, 1.0 - c * c))
        if abs(det.skew) * det.bar_height_px < 1.0:
            s = 0.0
        s = math.copysign(s, det.skew)
        fx, fy = d + off * c, -off * s
        d, hd = math.hypot(fx, fy), wrap_angle(hd + math.atan2(fy, fx))
    return d, hd


def sighting(det: Detection, K: L.CameraIntrinsics, pan: float, tilt: float,
             scale_of: Callable[[int], float] = lambda code: 1.0, rp: RangeParams | None = None) -> Sighting | None:
    """The fuzzy sighting of a detection, or None if beyond the range limit."""
    rp = rp or RangeParams()
    scale = float(scale_of(det.code))
    d, hd = locate(det, K, pan, tilt, scale, rp)
    if not math.isfinite(d) or d > rp.limit(scale) or d <= 0.0:
        return None
    ds = rp.dist_spread0 + rp.dist_spread_k * d * d / scale
    if rp.quality_spread:
        ds += d * rp.quality_widening(det)
    hs = rp.head_spread0 + rp.head_spread_k * d / scale
    dist = Fuzzy.triangular(max(0.0, d - ds), d, d + ds)
    return Sighting(det.code, dist, Fuzzy.around(hd, hs), d, hd, det)


def sightings(dets: Sequence[Detection], K: L.CameraIntrinsics, pan: float, tilt: float,
              scale_of: Callable[[int], float] = lambda code: 1.0, rp: RangeParams | None = None) -> list[Sighting]:
    """Sightings of all detections within range, one per code (the most
    head-on view of a box whose two sides are seen)."""
    best: dict[int, Sighting] = {}
    for det in dets:
        s = sighting(det, K, pan, tilt, scale_of, rp)
        if s is None:
            continue
        o = best.get(s.code)
        if o is None or det.cos_view * det.bar_height_px > o.detection.cos_view * o.detection.bar_height_px:
            best[s.code] = s
    return sorted(best.values(), key=lambda s: s.code)


class Confirmer:
    """The paper's "recognised several times with the same code before
    informing": a sighting is passed on once its code has been seen in at
    least ``required`` of the last ``window`` frames at a consistent place
    (heading within ``max_heading_jump`` radians of the previous sighting of
    that code).  Pure state, no clock: call :meth:`update` once per frame
    (of the same view); :meth:`reset` when the camera moves to a new view."""

    def __init__(self, required: int = 2, window: int = 3, max_heading_jump: float = math.radians(6.0)):
        if not 1 <= required <= window:
            raise ValueError(f"need 1 <= required <= window, got {required}, {window}")
        self.required, self.window, self.max_heading_jump = required, window, max_heading_jump
        self._hist: list[dict[int, float]] = []

    def reset(self) -> None:
        self._hist.clear()

    def update(self, seen: Sequence[Sighting]) -> list[Sighting]:
        frame = {s.code: s.heading_rad for s in seen}
        self._hist.append(frame)
        del self._hist[:-self.window]
        out = []
        for s in seen:
            n = 0
            for past in self._hist:
                h = past.get(s.code)
                if h is not None and abs(wrap_angle(h - s.heading_rad)) <= self.max_heading_jump:
                    n += 1
            if n >= self.required:
                out.append(s)
        return out
