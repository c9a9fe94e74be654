"""Obstacle growing and tangential avoidance for the Pilot (paper 4.1, Fig. 15).

Pure geometry in the egocentric frame (robot at the origin, x forward, y
left): point obstacles (landmarks, bumped points) grown to circles, linear
obstacles (a blocked edge between two landmarks) grown to rounded
rectangles (capsules).  The robot is "about to enter" a forbidden area when
the ray along its intended direction enters one within the look-ahead
distance (or it is already inside); the avoiding direction is tangential
to the grown obstacle, on the side nearer the intended direction.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from services.core.fuzzy import wrap_atan2


@dataclass(frozen=True)
class Circle:
    x: float
    y: float
    r: float
    key: str


@dataclass(frozen=True)
class Capsule:
    x1: float
    y1: float
    x2: float
    y2: float
    r: float
    key: str

    def nearest(self, px: float = 0.0, py: float = 0.0) -> tuple[float, float]:
        dx, dy = self.x2 - self.x1, self.y2 - self.y1
        L2 = dx * dx + dy * dy
        t = 0.0 if L2 <= 1e-12 else max(0.0, min(1.0, ((px - self.x1) * dx + (py - self.y1) * dy) / L2))
        return self.x1 + t * dx, self.y1 + t * dy


def ray_circle_entry(theta: float, cx: float, cy: float, r: float) -> float | None:
    """Distance along the ray from the origin at angle theta where it enters
    the circle; 0 if the origin is inside; None if it never does."""
    if cx * cx + cy * cy <= r * r:
        return 0.0
    ux, uy = math.cos(theta), math.sin(theta)
    b = cx * ux + cy * uy
    if b <= 0:
        return None
    disc = b * b - (cx * cx + cy * cy - r * r)
    if disc < 0:
        return None
    return b - math.sqrt(disc)


def ray_capsule_entry(theta: float, cap: Capsule, step: float = 0.05, reach: float = 3.0) -> float | None:
    """Entry distance of the ray into a capsule (sampled; exact enough at 5 cm)."""
    ux, uy = math.cos(theta), math.sin(theta)
    s = 0.0
    while s <= reach:
        nx, ny = cap.nearest(s * ux, s * uy)
        if (s * ux - nx) ** 2 + (s * uy - ny) ** 2 <= cap.r * cap.r:
            return s
        s += step
    return None


def _dist(ob) -> tuple[float, float, float]:
    """Distance from the robot to the obstacle's core, its bearing and radius."""
    cx, cy = (ob.x, ob.y) if isinstance(ob, Circle) else ob.nearest()
    return math.hypot(cx, cy), math.atan2(cy, cx), ob.r


def blocks(ob, theta: float, lookahead: float) -> bool:
    """Does moving along ``theta`` enter the grown obstacle within ``lookahead``?
    Inside one, only a direction with a component towards it is blocked."""
    d, a, r = _dist(ob)
    if d <= r:
        return math.cos(theta - a) > 0.0
    e = ray_circle_entry(theta, ob.x, ob.y, ob.r) if isinstance(ob, Circle) else ray_capsule_entry(theta, ob)
    return e is not None and e <= lookahead


def avoid(obstacles, desired: float, lookahead: float, prefer_side: int = 0, step_deg: float = 5.0):
    """Paper 4.1: if moving along ``desired`` would enter a forbidden area
    within ``lookahead``, the nearest direction that does not - the tangent
    to the grown obstacle - as ``(obstacle, direction, side)``, side +1 for
    left and -1 for right; None when safe.  ``prefer_side`` (+1/-1) keeps the
    side chosen before, so the robot does not dither between the two
    tangents of one obstacle."""
    near = [ob for ob in obstacles if _dist(ob)[0] <= lookahead + ob.r + 1e-9]
    hit = [ob for ob in near if blocks(ob, desired, lookahead)]
    if not hit:
        return None
    first = min(hit, key=lambda ob: _dist(ob)[0] - ob.r)
    step = math.radians(step_deg)
    sides = (prefer_side, -prefer_side) if prefer_side else (1, -1)
    found: dict[int, float] = {}
    for k in range(1, int(round(math.pi / step)) + 1):
        for side in (1, -1):
            if side in found:
                continue
            th = wrap_atan2(desired + side * k * step)
            if not any(blocks(ob, th, lookahead) for ob in near):
                found[side] = th
        if found:
            break
    if not found:  # boxed in: back out the way we came
        return first, wrap_atan2(desired + math.pi), 0
    side = next(s for s in sides if s in found)
    return first, found[side], side


def passes_landmark(a, b, landmarks, clearance: float) -> bool:
    """Does the segment between landmarks ``a`` and ``b`` pass within
    ``clearance`` of a third located landmark (between its ends)?  Such a
    segment is two segments, not one: a wall along it would run through
    that landmark's box, and the bumps on it belong to the shorter pair."""
    (ax, ay), (bx, by) = landmarks[a], landmarks[b]
    dx, dy = bx - ax, by - ay
    L2 = dx * dx + dy * dy
    if L2 < 1e-12:
        return False
    L = math.sqrt(L2)
    for c, (cx, cy) in landmarks.items():
        if c == a or c == b:
            continue
        t = ((cx - ax) * dx + (cy - ay) * dy) / L2
        if 0.0 < t < 1.0 and abs((cx - ax) * dy - (cy - ay) * dx) / L <= clearance:
            return True
    return False


def line_distance(point, landmarks, pair) -> float:
    """How far ``point`` is from the line through the landmarks of ``pair``."""
    (ax, ay), (bx, by) = landmarks[pair[0]], landmarks[pair[1]]
    dx, dy = bx - ax, by - ay
    L = math.hypot(dx, dy)
    if L < 1e-9:
        return math.dist(point, (ax, ay))
    return abs((point[0] - ax) * dy - (point[1] - ay) * dx) / L


def linear_obstacles(points, landmarks, tol: float, max_gap: float, min_points: int, max_len: float = 5.0,
                     edges: set | None = None, min_extent: float = 0.0, prefer: set | None = None,
                     prefer_margin: float = 0.0):
    """Pairs of landmarks (a, b) with a series of bumped points along the
    segment between them, consecutive points closer than ``max_gap``
    (paper 4.1).  ``points``: [(x, y)]; ``landmarks``: {code: (x, y)}.

    A bump can only belong to one linear obstacle: pairs are taken greedily,
    the one whose segment explains the most bumps, most closely, first, and
    its bumps are not counted again (two segments from one landmark that
    both pass near the same bumps would otherwise both be reported).
    ``edges`` (frozensets of two codes), when given, are the only pairs
    considered: the edges of the topological map, where a blocked arc is
    what the Navigation system can use.  ``min_extent``: the run of bumps
    must span at least this far along the segment.  ``prefer`` (frozensets):
    pairs taken first when their bumps lie, on average, within
    ``prefer_margin`` of as near their segment as the nearer pair's."""
    codes = sorted(landmarks)
    cands = []  # a segment through a third landmark is two (passes_landmark)
    for i, a in enumerate(codes):
        ax, ay = landmarks[a]
        for b in codes[i + 1:]:
            if edges is not None and frozenset((a, b)) not in edges:
                continue
            bx, by = landmarks[b]
            dx, dy = bx - ax, by - ay
            L = math.hypot(dx, dy)
            if L < 1e-6 or L > max_len or passes_landmark(a, b, landmarks, tol):
                continue
            on = []
            for k, (px, py) in enumerate(points):
                t = ((px - ax) * dx + (py - ay) * dy) / (L * L)
                if not 0.0 <= t <= 1.0:
                    continue
                dist = abs((px - ax) * dy - (py - ay) * dx) / L
                if dist <= tol:
                    on.append((t * L, dist, k))
            if len(on) < min_points:
                continue
            on.sort()
            # the longest run of points with gaps below max_gap
            best, run = [on[0]], [on[0]]
            for prev, cur in zip(on, on[1:]):
                run = run + [cur] if cur[0] - prev[0] <= max_gap else [cur]
                if len(run) > len(best):
                    best = run
            # the run must extend along the edge: a wall that only crosses the
            # edge leaves bumps near one point of it
            if len(best) >= min_points and best[-1][0] - best[0][0] >= min_extent:
                mean = sum(d for _, d, _ in best) / len(best)
                if prefer is not None and frozenset((a, b)) in prefer:
                    mean -= prefer_margin
                cands.append((-len(best), mean, (a, b), {k for _, _, k in best}))
    cands.sort()
    out, used = [], set()
    for _, _, pair, ks in cands:
        if ks & used:
            continue
        used |= ks
        out.append(pair)
    return out


def edge_of_bump(point, landmarks, edges, tol: float, end_margin: float = 0.1):
    """The map edge a bump lies on, judged when it happens: ``(edge, s)`` with
    ``edge`` the pair (a, b), a < b, of the landmarks whose segment passes
    within ``tol`` of the bumped ``point`` (the nearest such segment), and
    ``s`` the distance along it from ``a``; None when no edge is near.

    Both the bumped point and the landmarks are egocentric at the moment of
    the bump, so odometry drift does not enter; ``s`` is measured along the
    edge, between landmarks, so bumps made at different times and places
    compare without odometry either.  Points within ``end_margin`` of
    either end are the landmarks' boxes, not the edge.  A segment that passes
    within ``tol`` of a third landmark is never the one (:func:`passes_landmark`)."""
    px, py = point
    best = None
    for e in edges:
        a, b = sorted(e)
        if a not in landmarks or b not in landmarks:
            continue
        (ax, ay), (bx, by) = landmarks[a], landmarks[b]
        dx, dy = bx - ax, by - ay
        L = math.hypot(dx, dy)
        if L < 1e-6:
            continue
        s = ((px - ax) * dx + (py - ay) * dy) / L
        if not end_margin <= s <= L - end_margin:
            continue
        dist = abs((px - ax) * dy - (py - ay) * dx) / L
        if dist <= tol and (best is None or dist < best[0]) and not passes_landmark(a, b, landmarks, tol):
            best = (dist, (a, b), s)
    return None if best is None else (best[1], best[2])


class EdgeEvidence:
    """Bump episodes per map edge (paper 4.1: a series of bumps along the line
    between two landmarks is a linear obstacle).  An edge is blocked when it
    has ``min_episodes`` separate contacts spread at least ``min_spread``
    metres along it within ``memory_s`` seconds.  One contact episode (the
    bumper pressed for a while at one spot) counts once."""

    def __init__(self, min_episodes: int = 2, min_spread: float = 0.35, memory_s: float = 120.0,
                 episode_gap_s: float = 1.0, episode_dist: float = 0.1) -> None:
        self.min_episodes, self.min_spread, self.memory_s = min_episodes, min_spread, memory_s
        self.episode_gap_s, self.episode_dist = episode_gap_s, episode_dist
        self.by_edge: dict[tuple, list[list[float]]] = {}  # edge -> [[t_last, s], ...]

    def add(self, edge: tuple, s: float, now: float) -> bool:
        """Record a bump at ``s`` along ``edge``; True when the edge is now blocked."""
        eps = [ep for ep in self.by_edge.get(edge, []) if now - ep[0] <= self.memory_s]
        last = eps[-1] if eps else None
        if last is not None and now - last[0] <= self.episode_gap_s and abs(s - last[1]) <= self.episode_dist:
            last[0] = now  # the same contact, still pressed
        else:
            eps.append([now, s])
        self.by_edge[edge] = eps
        spread = max(ep[1] for ep in eps) - min(ep[1] for ep in eps)
        return len(eps) >= self.min_episodes and spread >= self.min_spread
