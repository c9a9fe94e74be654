"""A way round known grown obstacles (beyond the paper's 4.1 and 3.4).

The paper's avoidance is tangential: when the intended direction would
enter a grown obstacle within the look-ahead, move along the nearer
tangent.  In a row or a pocket of bumped boxes that choice is local: the
robot slides to one end of the row, the navigation turns it back towards
the target, the tangent of the next box points the other way, and it
scribbles in front of the row until the trial ends.  Here the same grown
obstacles (circles and capsules, egocentric) are unioned and the shortest
way round them to a goal point is found on their visibility graph, as a
local planner does on its costmap.  The Pilot follows the first leg.
The Map Manager's metric route (``route: metric``) uses the same search
over the whole known world: landmarks, walls and bumped points, to the
target.

Pure geometry with shapely and networkx; no transport, no clock.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import networkx as nx
import numpy as np
import shapely
import shapely.ops
from shapely.geometry import LineString, Point

QUAD_SEGS = 2      # a circle is an octagon...
OUTSET = 1.0 / math.cos(math.pi / (4 * QUAD_SEGS))  # ... round it, not in it (its sides touch the circle)
INFLATE = 0.03     # the graph's corners sit this far outside the obstacles
INSIDE_GAP = 0.02  # an obstacle the robot is in is shrunk to leave it this far outside
SIDE_TOL = 0.05    # a corner this close to the straight way is on neither side of it
MOST = 96          # at most this many circles, and half as many capsules, count: the nearest


@dataclass(frozen=True)
class Plan:
    direction: float           # of the first leg, radians, egocentric
    side: int                  # +1: the way passes left of the straight way to the goal, -1 right, 0 straight
    length: float              # metres to the goal
    waypoints: tuple[tuple[float, float], ...]
    corners: int = 0           # the visibility graph's corners (its size)

    @property
    def straight(self) -> bool:
        return len(self.waypoints) == 1


def _shapes(circles, capsules, extra: float):
    """The obstacles as polygons round their circles and capsules, unioned."""
    parts = []
    if circles:
        c = np.asarray(circles, dtype=float)
        parts.append(shapely.buffer(shapely.points(c[:, :2]), c[:, 2] * OUTSET + extra, quad_segs=QUAD_SEGS))
    if capsules:
        k = np.asarray(capsules, dtype=float)
        lines = shapely.linestrings(k[:, :4].reshape(-1, 2, 2))
        parts.append(shapely.buffer(lines, k[:, 4] * OUTSET + extra, quad_segs=QUAD_SEGS))
    return shapely.union_all(np.concatenate(parts))


def _seg_dist(x1: float, y1: float, x2: float, y2: float) -> float:
    """Distance from the origin to the segment."""
    dx, dy = x2 - x1, y2 - y1
    L2 = dx * dx + dy * dy
    t = 0.0 if L2 <= 1e-12 else max(0.0, min(1.0, -(x1 * dx + y1 * dy) / L2))
    return math.hypot(x1 + t * dx, y1 + t * dy)


def _leave_robot_out(circles, capsules):
    """Shrink every obstacle the robot (the origin) is inside so that it is
    just outside: right after a bump the robot is within the bumped point's
    grown circle, and the way out is round it, not through it."""
    cs = [(x, y, min(r, (math.hypot(x, y) - INSIDE_GAP) / OUTSET)) for x, y, r in circles]
    ks = [(x1, y1, x2, y2, min(r, (_seg_dist(x1, y1, x2, y2) - INSIDE_GAP) / OUTSET)) for x1, y1, x2, y2, r in capsules]
    return [c for c in cs if c[2] > 0.05], [k for k in ks if k[4] > 0.05]


def _nearest(obs: list, most: int, gap) -> list:
    """At most ``most`` of the obstacles, the nearest (by ``gap``), in their own order."""
    if len(obs) <= most:
        return obs
    keep = set(sorted(range(len(obs)), key=lambda i: (gap(obs[i]), i))[:most])
    return [o for i, o in enumerate(obs) if i in keep]


def _out_of(geom, x: float, y: float) -> tuple[float, float]:
    """A point just outside ``geom`` near (x, y) (the point itself when outside)."""
    p = Point(x, y)
    if not geom.contains(p):
        return x, y
    poly = next((g for g in getattr(geom, "geoms", (geom,)) if g.contains(p)), geom)
    q = shapely.ops.nearest_points(poly.boundary, p)[0]
    dx, dy = q.x - x, q.y - y
    n = math.hypot(dx, dy) or 1.0
    return q.x + INFLATE * dx / n, q.y + INFLATE * dy / n


def plan(circles, capsules, goal: tuple[float, float], prefer_side: int = 0, side_cost: float = 0.0,
         reach: float = 6.0, most: int = MOST) -> Plan | None:
    """The shortest way from the robot (the origin) to ``goal`` that enters
    none of the grown obstacles: ``circles`` (x, y, r) and ``capsules``
    (x1, y1, x2, y2, r), egocentric.  A goal inside an obstacle moves to its
    edge.  Obstacles farther than ``reach`` are left out, and only the
    ``most`` nearest circles and ``most // 2`` nearest capsules count (a
    bound on the graph: the Visual Memory holds up to 200 bumps).  An
    obstacle the robot is in is shrunk to leave it just outside, so the way
    out may pass as close to that bumped point as the robot is now.  Two
    ways round of about the same length must not swap as the robot moves:
    when the best way passes on the other side than ``prefer_side`` (+1 left
    of the straight way, -1 right), the best way on that side is taken if it
    is at most ``side_cost`` metres longer.  None when no way exists."""
    gx, gy = goal
    if math.hypot(gx, gy) < 1e-6:  # at the goal already
        return Plan(0.0, 0, 0.0, ((gx, gy),))
    circles = _nearest([c for c in circles if math.hypot(c[0], c[1]) - c[2] <= reach], most,
                       lambda c: math.hypot(c[0], c[1]) - c[2])
    gap = [(k, _seg_dist(*k[:4]) - k[4]) for k in capsules]
    capsules = [k for k, _ in _nearest([kg for kg in gap if kg[1] <= reach], most // 2, lambda kg: kg[1])]
    circles, capsules = _leave_robot_out(circles, capsules)
    if not circles and not capsules:
        return Plan(math.atan2(gy, gx), 0, math.hypot(gx, gy), ((gx, gy),))
    base = _shapes(circles, capsules, 0.0)
    grown = _shapes(circles, capsules, INFLATE)
    gx, gy = _out_of(grown, gx, gy)
    shapely.prepare(base)
    start_goal = LineString([(0.0, 0.0), (gx, gy)])
    goal_dir = math.atan2(gy, gx)
    if not base.intersects(start_goal):
        return Plan(goal_dir, 0, math.hypot(gx, gy), ((gx, gy),))
    # the corners: the vertices of the inflated outline that stick out into free space (holes included)
    corners = []
    for poly in getattr(grown, "geoms", (grown,)):
        corners.append(_convex(poly.exterior, 1.0))
        corners.extend(_convex(r, -1.0) for r in poly.interiors)
    nodes = np.vstack([[[0.0, 0.0], [gx, gy]], *corners])
    n = len(nodes)
    ii, jj = np.triu_indices(n, k=1)
    keep = ~((ii == 0) & (jj == 1))  # the straight way is known to be blocked
    ii, jj = ii[keep], jj[keep]
    segs = shapely.linestrings(np.stack([nodes[ii], nodes[jj]], axis=1))
    free = ~shapely.intersects(base, segs)  # base first: its prepared form is used
    g = nx.Graph()
    g.add_nodes_from(range(n))
    lens = np.hypot(*(nodes[ii] - nodes[jj]).T)
    g.add_weighted_edges_from((int(a), int(b), float(L)) for a, b, L in zip(ii[free], jj[free], lens[free]))
    # which side of the straight way each corner lies on (0: on it)
    d = max(math.hypot(gx, gy), 1e-9)
    off = (gx * nodes[:, 1] - gy * nodes[:, 0]) / d
    sides = np.where(off > SIDE_TOL, 1, np.where(off < -SIDE_TOL, -1, 0))
    best = _shortest(g, nodes, sides)
    if best is None:
        return None
    if prefer_side and best[2] == -prefer_side:
        other = _shortest(g.subgraph([k for k in range(n) if sides[k] != -prefer_side]), nodes, sides)
        if other is not None and other[1] <= best[1] + side_cost:
            best = other
    path, length, side = best
    pts = tuple((float(nodes[k][0]), float(nodes[k][1])) for k in path[1:])
    return Plan(math.atan2(pts[0][1], pts[0][0]), side, length, pts, n - 2)


def _convex(ring, sign: float) -> np.ndarray:
    """The vertices of a ring where the obstacle is convex (those a shortest
    way can bend round): left turns of an outer ring taken counter-clockwise,
    right turns of a hole's."""
    pts = np.asarray(ring.coords)[:-1]
    if not shapely.is_ccw(ring):
        pts = pts[::-1]
    a, b = pts - np.roll(pts, 1, axis=0), np.roll(pts, -1, axis=0) - pts
    cross = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return pts[sign * cross > 1e-12].reshape(-1, 2)


def _shortest(g, nodes, sides):
    """(path, length, side) from node 0 to node 1, the side being that of its
    first corner off the straight way; None without a way (the robot, node
    0, and the goal, node 1, lie on the straight way: every subgraph by side
    keeps them)."""
    try:
        length, path = nx.single_source_dijkstra(g, 0, 1, weight="weight")
    except nx.NetworkXNoPath:
        return None
    side = next((int(sides[k]) for k in path[1:-1] if sides[k]), 0)
    return path, float(length), side
