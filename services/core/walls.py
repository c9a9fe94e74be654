"""Walls found by bumping alone (beyond the paper's 4.1).

The paper knows a linear obstacle only as a blocked edge between two
landmarks.  A room's own walls have no landmark at either end, and a wall
between two landmarks that are not located is not one either: the robot
bumps along them again and again, and a route round the outermost
landmark sends it to squeeze between that landmark and the room's wall.
Here a row of bumped points that lie on a line, off every located
landmark's box and off every known wall, is a wall: a segment through
them, lengthened at both ends (a wall goes on beyond the stretch the robot
touched), but never past a located landmark whose box its line runs
through (a wall between landmarks ends at them, and the way round goes
past its end).

Pure geometry with numpy; no transport, no clock.  Egocentric.
"""
from __future__ import annotations

import math

import numpy as np

Segment = tuple[float, float, float, float]


def seg_dist(px, py, ax, ay, bx, by):
    """Distances (vectorised over the points) from points to the segment a-b."""
    dx, dy = bx - ax, by - ay
    L2 = dx * dx + dy * dy
    t = np.clip(((px - ax) * dx + (py - ay) * dy) / max(L2, 1e-12), 0.0, 1.0)
    return np.hypot(px - (ax + t * dx), py - (ay + t * dy))


def explained(P: np.ndarray, discs, walls=(), tol: float = 0.0) -> np.ndarray:
    """Which of the points ``P`` (n x 2) something known accounts for: within
    the radius of one of the ``discs`` [(x, y, r)] (a landmark's box), or
    within ``tol`` of one of the ``walls`` (segments)."""
    out = np.zeros(len(P), dtype=bool)
    for x, y, r in discs:
        out |= np.hypot(P[:, 0] - x, P[:, 1] - y) <= r
    for ax, ay, bx, by in walls:
        out |= seg_dist(P[:, 0], P[:, 1], ax, ay, bx, by) <= tol
    return out


def bump_walls(points, landmarks: dict, walls=(), tol: float = 0.12, min_points: int = 3,
               min_span: float = 0.5, max_gap: float = 1.0, extend: float = 2.0, box_margin: float = 0.15,
               stop_margin: float = 0.05, most: int = 80, max_walls: int = 4, anchors: dict | None = None,
               near: float | None = None) -> list[Segment]:
    """Walls (x1, y1, x2, y2) through rows of bumped ``points`` [(x, y)].

    ``landmarks``: {code: (x, y, half side)} of the located landmarks; a bump
    within ``half * sqrt(2) + box_margin`` of one is on its box, not a wall.
    ``walls``: known walls as segments; a bump within ``tol`` of one is
    explained already.  Of what is left (the ``most`` nearest the robot, the
    origin), a row is at least ``min_points`` bumps within ``tol`` of one
    line, consecutive ones at most ``max_gap`` apart along it, spanning at
    least ``min_span`` (more than the side of the largest landmark box).
    Rows are taken greedily, the one with the most bumps first, each bump in
    one row only, at most ``max_walls``.  Each wall is the row's total
    least-squares line from its first to its last bump, lengthened by
    ``extend`` at each end, but stopped at a located landmark whose box its
    line runs through (within ``half * sqrt(2) + stop_margin`` of its
    centre).  With ``near`` set, a row is a wall only if it passes within
    ``half * sqrt(2) + near`` of one of the ``anchors`` ({code: (x, y, half
    side)}, e.g. the located landmarks but the target): the wall beside a
    landmark that a way round the landmark runs into, not a row of boxes in
    the open (a row that is not is passed over, its bumps used up)."""
    P = np.asarray(list(points), dtype=float).reshape(-1, 2)
    if len(P) < min_points:
        return []
    boxes = [(x, y, half * math.sqrt(2.0) + box_margin) for x, y, half in landmarks.values()]
    P = P[~explained(P, boxes, walls, tol)]
    if len(P) > most:
        P = P[np.argsort(np.hypot(P[:, 0], P[:, 1]), kind="stable")[:most]]
    out: list[Segment] = []
    free = np.ones(len(P), dtype=bool)
    while len(out) < max_walls and free.sum() >= min_points:
        row = _best_row(P, free, tol, min_points, min_span, max_gap)
        if row is None:
            break
        free[row] = False
        if near is not None and not _beside(P[row], anchors or {}, near):
            continue
        out.append(_wall_of(P[row], landmarks, extend, stop_margin))
    return out


def _best_row(P: np.ndarray, free: np.ndarray, tol: float, min_points: int, min_span: float,
              max_gap: float) -> np.ndarray | None:
    """Indices (into P) of the largest row among the free points, or None."""
    idx = np.nonzero(free)[0]
    Q = P[idx]
    n = len(Q)
    ii, jj = np.triu_indices(n, k=1)
    d = Q[jj] - Q[ii]
    L = np.hypot(d[:, 0], d[:, 1])
    ok = L >= 0.25  # a line through two bumps this far apart is well defined
    ii, jj, d, L = ii[ok], jj[ok], d[ok], L[ok]
    if not len(ii):
        return None
    u = d / L[:, None]                                  # (pairs, 2) directions
    rel = Q[None, :, :] - Q[ii][:, None, :]             # (pairs, n, 2)
    off = np.abs(rel[..., 0] * u[:, 1, None] - rel[..., 1] * u[:, 0, None])
    along = rel[..., 0] * u[:, 0, None] + rel[..., 1] * u[:, 1, None]
    near = off <= tol
    counts = near.sum(axis=1)
    best = None
    # the candidate lines in order: most bumps near them, then the least mean offset
    mean_off = np.where(near, off, 0.0).sum(axis=1) / np.maximum(counts, 1)
    for k in np.lexsort((mean_off, -counts)):
        if counts[k] < min_points or (best is not None and counts[k] <= len(best)):
            break
        on = np.nonzero(near[k])[0]
        a = along[k, on]
        order = np.argsort(a, kind="stable")
        on, a = on[order], a[order]
        # the longest run with gaps of at most max_gap
        cuts = np.nonzero(np.diff(a) > max_gap)[0] + 1
        for run in np.split(np.arange(len(on)), cuts):
            if len(run) >= min_points and a[run[-1]] - a[run[0]] >= min_span and (best is None or len(run) > len(best)):
                best = on[run]
    return None if best is None else idx[best]


def _line(R: np.ndarray) -> tuple[np.ndarray, np.ndarray, float, float]:
    """The row ``R``'s total least-squares line: its centre, its direction,
    and where its first and last bump lie along it."""
    c = R.mean(axis=0)
    u = np.linalg.svd(R - c)[2][0]
    a = (R - c) @ u
    return c, u, float(a.min()), float(a.max())


def _beside(R: np.ndarray, anchors: dict, near: float) -> bool:
    """Whether the row ``R`` (from its first to its last bump along its
    line) passes within ``half * sqrt(2) + near`` of an anchor's centre."""
    if not anchors:
        return False
    c, u, lo, hi = _line(R)
    x, y, half = np.asarray(list(anchors.values()), dtype=float).T
    p, q = c + lo * u, c + hi * u
    return bool(np.any(seg_dist(x, y, *p, *q) <= half * math.sqrt(2.0) + near))


def _wall_of(R: np.ndarray, landmarks: dict, extend: float, stop_margin: float) -> Segment:
    """The segment through the row ``R`` (its total least-squares line),
    lengthened by ``extend`` at both ends unless a located landmark stops it."""
    c, u, lo, hi = _line(R)
    elo, ehi = lo - extend, hi + extend
    for x, y, half in landmarks.values():
        rx, ry = x - c[0], y - c[1]
        t = rx * u[0] + ry * u[1]
        if abs(rx * u[1] - ry * u[0]) > half * math.sqrt(2.0) + stop_margin:
            continue
        if hi <= t < ehi:
            ehi = t
        elif elo < t <= lo:
            elo = t
    p, q = c + elo * u, c + ehi * u
    return (float(p[0]), float(p[1]), float(q[0]), float(q[1]))
