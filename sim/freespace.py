"""The robot's free space, from the truth: shortest paths to the target.

Only the simulator side (the referee, the scenario generator) may use this:
it reads the whole scenario.

The model
---------
The robot is a 0.50 x 0.50 m square that turns on the spot, so at any
heading it stays inside the disc of its half diagonal, ``ROBOT_RADIUS_M``
(0.354 m) round its centre.  Every static shape of the world (the landmark
boxes, the target's included, the box obstacles, the wall obstacles as their
0.10 m thick rectangles, see ``sim/physics.py``) is grown by that radius with
shapely; the arena is shrunk by it.  What is left is where the robot's
centre may be.  The grown shapes are polygons whose rounded corners
*circumscribe* the true circular arcs (the buffer distance is
``radius / cos(pi / (4 * QUAD_SEGS))``), so a path in this model is a
collision-free path for the square robot at every heading: the model is
conservative by at most ``BUFFER_EXCESS`` (a few centimetres) per shape.

The goal is the success region of the referee: the points whose distance to
the target's box is at most ``SUCCESS_DISTANCE_M`` (``sim/referee.py``: the
robot's centre to the nearest point of the box), that is the target's
footprint grown by 0.6 m, less what the obstacles take.

The shortest path in that model is found on a visibility graph (networkx):
the nodes are the grown polygons' vertices that lie in free space; an edge
joins two of them when the segment is tangent to both their polygons and
crosses no grown polygon (an STRtree query).  Each node is also joined to
the nearest point of the goal region when that segment is free, and to the
points where the goal region's boundary meets an obstacle's (where the
nearest point is not reachable straight).  Dijkstra from the goal gives
every node's distance to it once per scenario; a start then costs one
visibility query.  A start that is itself inside a grown shape (the square
at its heading fits, the disc does not) is first moved to the nearest free
point, and that step counts in the length.
"""
from __future__ import annotations

import json
import math
from collections import OrderedDict
from dataclasses import dataclass, field

import networkx as nx
import numpy as np
import shapely
import shapely.ops
from shapely.geometry import Point, Polygon, box

from .scenario import ROBOT_LENGTH, ROBOT_WIDTH, Scenario

SUCCESS_DISTANCE_M = 0.6                                   # the referee's success radius
ROBOT_RADIUS_M = math.hypot(ROBOT_LENGTH, ROBOT_WIDTH) / 2  # 0.354 m: the footprint at any heading
QUAD_SEGS = 2                                              # segments per quarter circle of a grown corner
BUFFER_EXCESS = 1.0 / math.cos(math.pi / (4 * QUAD_SEGS)) - 1.0   # 8.2 %: circumscribing arcs
GOAL_QUAD_SEGS = 16                                        # the goal region is inscribed: never too big
_EPS = 1e-7


def obstacle_footprints(scenario: Scenario) -> list[Polygon]:
    """Every static shape inside the arena, as in ``sim/physics.py``: the
    landmark boxes (the target's too), the box obstacles and the walls."""
    polys = [Polygon(lm.corners()) for lm in scenario.landmarks]
    polys += [Polygon(ob.corners()) for ob in scenario.boxes]
    polys += [Polygon(w.corners()) for w in scenario.walls]
    return polys


def success_region(scenario: Scenario) -> Polygon:
    """Where the robot's centre counts as at the target (distance to the
    target's box at most ``SUCCESS_DISTANCE_M``)."""
    return Polygon(scenario.target_landmark.corners()).buffer(SUCCESS_DISTANCE_M, quad_segs=GOAL_QUAD_SEGS)


@dataclass
class FreeSpace:
    """The free space of one scenario for a robot of ``radius``, with every
    visibility-graph node's shortest distance to the success region."""

    scenario: Scenario
    radius: float = ROBOT_RADIUS_M
    grown: list[Polygon] = field(init=False)
    free: object = field(init=False)          # Polygon or MultiPolygon: where the centre may be
    goal: object = field(init=False)          # success region within ``free`` (may be empty)
    graph: nx.Graph = field(init=False)
    _cache: dict = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        scn, r = self.scenario, self.radius
        d = r * (1.0 + BUFFER_EXCESS)
        self.inner = box(d, d, scn.arena.width - d, scn.arena.height - d) if min(
            scn.arena.width, scn.arena.height) > 2 * d else Polygon()
        self.grown = [p.buffer(d, quad_segs=QUAD_SEGS) for p in obstacle_footprints(scn)]
        blocked = shapely.union_all(self.grown)
        self.free = self.inner.difference(blocked)
        self.goal = success_region(scn).intersection(self.free)
        # slightly shrunk copies: a segment that only touches a grown shape is free
        self._tree = shapely.STRtree([g.buffer(-1e-6, quad_segs=QUAD_SEGS) for g in self.grown])
        self._nodes, self._prev, self._next = self._graph_nodes()
        self._corners = self._goal_corners(blocked)
        self.graph = self._build_graph()
        self.dist, self.paths = nx.single_source_dijkstra(self.graph, "goal", weight="weight")

    # --- construction ---------------------------------------------------------------
    def _graph_nodes(self):
        pts, prev, nxt = [], [], []
        for g in self.grown:
            ring = np.asarray(g.exterior.coords)[:-1]
            pts.append(ring)
            prev.append(np.roll(ring, 1, axis=0))
            nxt.append(np.roll(ring, -1, axis=0))
        if not pts:
            z = np.zeros((0, 2))
            return z, z, z
        pts, prev, nxt = np.concatenate(pts), np.concatenate(prev), np.concatenate(nxt)
        keep = self._in_free(pts)
        return pts[keep], prev[keep], nxt[keep]

    def _in_free(self, pts: np.ndarray) -> np.ndarray:
        if len(pts) == 0 or self.inner.is_empty:
            return np.zeros(len(pts), dtype=bool)
        geoms = shapely.points(pts)
        ok = shapely.covers(self.inner.buffer(_EPS, join_style="mitre"), geoms)
        hit = self._tree.query(geoms, predicate="within")
        ok[hit[0]] = False
        return ok

    def _goal_corners(self, blocked) -> np.ndarray:
        """Points where the success region's boundary meets an obstacle's or
        the arena's: the goal's corners when its nearest point is blocked."""
        if self.goal.is_empty:
            return np.zeros((0, 2))
        ring = success_region(self.scenario).exterior
        cut = ring.intersection(shapely.union(blocked.boundary, self.inner.exterior))
        pts = shapely.get_coordinates(cut)
        if len(pts) == 0:
            return pts.reshape(0, 2)
        return pts[self._in_free(pts)]

    def _visible(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """For segments a[i]-b[i]: does none cross a grown shape's interior?"""
        if len(a) == 0:
            return np.zeros(0, dtype=bool)
        lines = shapely.linestrings(np.stack([a, b], axis=1))
        hit = self._tree.query(lines, predicate="intersects")
        ok = np.ones(len(a), dtype=bool)
        ok[hit[0]] = False
        return ok

    @staticmethod
    def _tangent(u, v, prev_u, next_u) -> np.ndarray:
        """Is the line u->v a supporting line of u's (convex) polygon at u?"""
        dx, dy = v[:, 0] - u[:, 0], v[:, 1] - u[:, 1]
        s1 = dx * (prev_u[:, 1] - u[:, 1]) - dy * (prev_u[:, 0] - u[:, 0])
        s2 = dx * (next_u[:, 1] - u[:, 1]) - dy * (next_u[:, 0] - u[:, 0])
        return s1 * s2 >= -1e-12

    def _goal_edges(self, pts: np.ndarray, prev=None, nxt=None) -> tuple[np.ndarray, list]:
        """Each point's cheapest straight way into the goal: (length, end point)."""
        n = len(pts)
        best = np.full(n, np.inf)
        ends: list = [None] * n
        if n == 0 or self.goal.is_empty:
            return best, ends
        near = shapely.get_coordinates(shapely.shortest_line(shapely.points(pts), self.goal)).reshape(n, 2, 2)[:, 1]
        cand = [near]
        cand += [np.broadcast_to(c, (n, 2)) for c in self._corners]
        for q in cand:
            q = np.ascontiguousarray(q)
            ok = self._visible(pts, q)
            if prev is not None:
                ok &= self._tangent(pts, q, prev, nxt) | (np.hypot(*(q - pts).T) < 1e-9)
            L = np.hypot(q[:, 0] - pts[:, 0], q[:, 1] - pts[:, 1])
            better = ok & (L < best)
            best[better] = L[better]
            for i in np.flatnonzero(better):
                ends[i] = (float(q[i, 0]), float(q[i, 1]))
        return best, ends

    def _build_graph(self) -> nx.Graph:
        g = nx.Graph()
        g.add_node("goal")
        P, A, B = self._nodes, self._prev, self._next
        n = len(P)
        g.add_nodes_from(range(n))
        if n:
            i, j = np.triu_indices(n, k=1)
            ok = self._tangent(P[i], P[j], A[i], B[i]) & self._tangent(P[j], P[i], A[j], B[j])
            i, j = i[ok], j[ok]
            ok = self._visible(P[i], P[j])
            i, j = i[ok], j[ok]
            L = np.hypot(*(P[i] - P[j]).T)
            g.add_weighted_edges_from(zip(i.tolist(), j.tolist(), L.tolist()))
        best, ends = self._goal_edges(P, A, B)
        for k in np.flatnonzero(np.isfinite(best)):
            g.add_edge(int(k), "goal", weight=float(best[k]), end=ends[k])
        return g

    # --- queries ----------------------------------------------------------------
    def path(self, x: float, y: float) -> tuple[float, list[tuple[float, float]]]:
        """Shortest path from (x, y) into the success region: its length and
        its corners (from (x, y) to the point where it enters the region).
        ``(inf, [])`` when there is none."""
        key = (round(x, 9), round(y, 9))
        if key in self._cache:
            return self._cache[key]
        out = self._path(x, y)
        self._cache[key] = out
        return out

    def _path(self, x: float, y: float) -> tuple[float, list[tuple[float, float]]]:
        s = Point(x, y)
        if success_region(self.scenario).covers(s):
            return 0.0, [(x, y)]
        if self.free.is_empty or self.goal.is_empty:
            return math.inf, []
        head: list[tuple[float, float]] = [(x, y)]
        extra = 0.0
        if not self.free.buffer(_EPS).covers(s):
            # the square fits at its heading but the disc does not: step out first
            q = shapely.ops.nearest_points(self.free, s)[0]
            extra = s.distance(q)
            x, y = q.x, q.y
            head.append((x, y))
        here = np.array([[x, y]])
        best, ends = self._goal_edges(here)
        total, route = float(best[0]), [ends[0]] if math.isfinite(best[0]) else []
        P = self._nodes
        if len(P):
            reach = np.array([self.dist.get(k, math.inf) for k in range(len(P))])
            cand = np.flatnonzero(np.isfinite(reach))
            if len(cand):
                u = np.broadcast_to(here, (len(cand), 2))
                v = P[cand]
                ok = self._tangent(v, u, self._prev[cand], self._next[cand]) & self._visible(u, v)
                cost = np.hypot(*(v - u).T) + reach[cand]
                cost[~ok] = np.inf
                k = int(np.argmin(cost)) if len(cost) else -1
                if k >= 0 and cost[k] < total:
                    total = float(cost[k])
                    node = int(cand[k])
                    chain = list(reversed(self.paths[node]))          # node ... goal
                    route = [tuple(map(float, P[c])) for c in chain[:-1]]
                    route.append(self.graph.edges[chain[-2], "goal"]["end"])
        if not math.isfinite(total):
            return math.inf, []
        pts = head + [p for p in route if p is not None]
        if head[-1] == pts[-1] and len(pts) > 1:
            pts = pts[:-1]
        return total + extra, pts


_SPACES: "OrderedDict[tuple[str, float], FreeSpace]" = OrderedDict()


def free_space(scenario: Scenario, radius: float = ROBOT_RADIUS_M) -> FreeSpace:
    """The scenario's :class:`FreeSpace`, cached on its content (a few recent ones)."""
    key = (json.dumps(scenario.model_dump(mode="json", by_alias=True), sort_keys=True), float(radius))
    fs = _SPACES.get(key)
    if fs is None:
        fs = _SPACES[key] = FreeSpace(scenario, radius)
        while len(_SPACES) > 16:
            _SPACES.popitem(last=False)
    else:
        _SPACES.move_to_end(key)
    return fs


def optimal_path(scenario: Scenario, start_index: int, *, radius: float = ROBOT_RADIUS_M
                 ) -> tuple[float, list[tuple[float, float]]]:
    """The shortest collision-free path of the robot's footprint from start
    ``start_index`` into the success region: (length in m, its corners).
    ``(inf, [])`` when the target cannot be reached."""
    st = scenario.starts[start_index]
    return free_space(scenario, radius).path(st.x, st.y)


def optimal_path_m(scenario: Scenario, start_index: int, *, radius: float = ROBOT_RADIUS_M) -> float:
    """Length (m) of :func:`optimal_path`; ``math.inf`` when infeasible, 0
    when the start is already within the success radius."""
    return optimal_path(scenario, start_index, radius=radius)[0]
