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


def _wrap(a: float) -> float:
    return math.atan2(math.sin(a), math.cos(a))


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


def tangent_directions(ob) -> tuple[float, float, bool]:
    """The two tangential directions past a grown obstacle and whether the
    robot is inside it.  Inside, the directions also lead outwards."""
    if isinstance(ob, Circle):
        cx, cy, r = ob.x, ob.y, ob.r
    else:
        cx, cy = ob.nearest()
        r = ob.r
    d = math.hypot(cx, cy)
    a = math.atan2(cy, cx)
    if isinstance(ob, Capsule):
        along = math.atan2(ob.y2 - ob.y1, ob.x2 - ob.x1)
        inside = d <= r
        if inside:  # along the obstacle, tilted away from it
            out = (r - d) / r * (math.pi / 3)
            t1, t2 = along, along + math.pi
            # tilt each away from the obstacle's side
            t1 = t1 - out if _wrap(t1 - a) > 0 else t1 + out
            t2 = t2 - out if _wrap(t2 - a) > 0 else t2 + out
            return _wrap(t1), _wrap(t2), True
        return _wrap(along), _wrap(along + math.pi), False
    if d > r:
        off = math.asin(min(1.0, r / d))
        return _wrap(a + off), _wrap(a - off), False
    out = math.pi / 2 + (r - d) / r * (math.pi / 4)
    return _wrap(a + out), _wrap(a - out), True


def avoid(obstacles, desired: float, lookahead: float, sticky: dict | None = None):
    """The obstacle the robot is about to enter along ``desired`` and the
    tangential direction to take, or None when safe.  ``sticky`` keeps the
    side chosen for each obstacle (key -> +1/-1) so the robot does not dither."""
    best = None
    for ob in obstacles:
        e = ray_circle_entry(desired, ob.x, ob.y, ob.r) if isinstance(ob, Circle) else ray_capsule_entry(desired, ob)
        if e is None or e > lookahead:
            continue
        if best is None or e < best[0]:
            best = (e, ob)
    if best is None:
        return None
    ob = best[1]
    t1, t2, inside = tangent_directions(ob)
    side = None if sticky is None else sticky.get(ob.key)
    if side is None:
        side = 1 if abs(_wrap(t1 - desired)) <= abs(_wrap(t2 - desired)) else -1
        if sticky is not None:
            sticky[ob.key] = side
    return ob, (t1 if side == 1 else t2), inside


def linear_obstacles(points, landmarks, tol: float, max_gap: float, min_points: int, max_len: float = 5.0):
    """Pairs of landmarks (a, b) with a series of bumped points along the
    segment between them, consecutive points closer than ``max_gap``
    (paper 4.1).  ``points``: [(x, y)]; ``landmarks``: {code: (x, y)}."""
    out = []
    codes = sorted(landmarks)
    for i, a in enumerate(codes):
        ax, ay = landmarks[a]
        for b in codes[i + 1:]:
            bx, by = landmarks[b]
            dx, dy = bx - ax, by - ay
            L = math.hypot(dx, dy)
            if L < 1e-6 or L > max_len:
                continue
            ts = []
            for px, py in points:
                t = ((px - ax) * dx + (py - ay) * dy) / (L * L)
                if not 0.0 <= t <= 1.0:
                    continue
                dist = abs((px - ax) * dy - (py - ay) * dx) / L
                if dist <= tol:
                    ts.append(t * L)
            if len(ts) < min_points:
                continue
            ts.sort()
            # the longest run of points with gaps below max_gap
            run = best = 1
            for k in range(1, len(ts)):
                run = run + 1 if ts[k] - ts[k - 1] <= max_gap else 1
                best = max(best, run)
            if best >= min_points:
                out.append((a, b))
    return out
