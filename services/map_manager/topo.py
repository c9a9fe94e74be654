"""Topological graph and diverting targets (paper sections 3.1, 3.4, 5.1).

One node ("topological unit") per region, an arc between two regions that
share an edge; an arc costs 1 by default and infinity when the Pilot has
reported an obstacle on the shared edge (beyond the paper, the Map Manager
adds the metres of the way through the edges crossed: ``metric_path``).  A diverting target is the edge
between the robot's region and the next region on the cheapest path to any
region holding the target (Fig. 11), given as (left, right): the landmark the
robot leaves on its left, and on its right, when crossing.  When the robot is
in no region or the cheapest path is infinite, the map is enlarged with
virtual landmarks and regions whose arcs cost high but finite (Fig. 12); an
edge with a virtual landmark is given as the direction to its midpoint.  When
the target is in no region, the diverting target is a visible landmark.

Everything is in the robot's egocentric frame: the robot is the origin.
"""
from __future__ import annotations

import heapq
import math
from dataclasses import dataclass
from typing import Hashable, Iterable

from shapely.geometry import LineString, Point

from services.map_manager.triangulation import Triangulation, orient

INF = math.inf


@dataclass(frozen=True)
class VirtualLandmark:
    """A landmark placed around the map to enlarge it (Fig. 12); not real."""

    k: int

    def __repr__(self) -> str:
        return f"V{self.k}"


def is_virtual(code) -> bool:
    return isinstance(code, VirtualLandmark)


class TopoGraph:
    """Region graph of a triangulation.

    ``blocked``: undirected edges with an obstacle (cost inf); ``virtual_cost``:
    cost of an arc between regions of which one has a virtual landmark;
    ``costs``: optional explicit cost per undirected edge."""

    def __init__(self, tri: Triangulation, blocked: Iterable[frozenset] = (), default_cost: float = 1.0,
                 virtual_cost: float = 100.0, costs: dict | None = None):
        self.tri = tri
        self.ids = list(tri.tris.keys())
        self.regions = [tri.tris[t] for t in self.ids]
        pos_of = {t: i for i, t in enumerate(self.ids)}
        blocked = {frozenset(e) for e in blocked}
        costs = costs or {}
        self.adj: list[list[tuple[int, float, tuple]]] = [[] for _ in self.ids]
        self.arcs: list[tuple[int, int, tuple, float]] = []
        for (a, b), t in tri.half.items():
            t2 = tri.half.get((b, a))
            if t2 is None or t > t2:
                continue
            e = frozenset((a, b))
            i, j = pos_of[t], pos_of[t2]
            virt = any(is_virtual(v) for v in self.regions[i]) or any(is_virtual(v) for v in self.regions[j])
            if e in blocked:
                cost = INF
            elif e in costs:
                cost = float(costs[e])
            elif virt:
                cost = float(virtual_cost)
            else:
                cost = float(default_cost)
            self.arcs.append((i, j, (a, b), cost))
            self.adj[i].append((j, cost, (a, b)))
            self.adj[j].append((i, cost, (a, b)))

    def region_of_point(self, p=(0.0, 0.0)) -> int | None:
        t, _ = self.tri.locate(p)
        return None if t is None else self.ids.index(t)

    def regions_with(self, code: Hashable) -> list[int]:
        return [i for i, r in enumerate(self.regions) if code in r]

    def shortest_path(self, start: int, goals: Iterable[int]) -> tuple[float, list[int]]:
        """Dijkstra from ``start`` to the nearest of ``goals``: (cost, regions).

        Infinite arcs are usable but make the cost infinite (so a blocked
        route is reported as such rather than as no route)."""
        goals = set(goals)
        if not goals:
            return INF, []
        dist = {start: 0.0}
        prev: dict[int, int] = {}
        heap = [(0.0, start)]
        done = set()
        found = None
        while heap:
            d, i = heapq.heappop(heap)
            if i in done:
                continue
            done.add(i)
            if i in goals:
                found = i
                break
            for j, c, _ in self.adj[i]:
                nd = d + c
                if j not in dist or nd < dist[j]:
                    dist[j] = nd
                    prev[j] = i
                    heapq.heappush(heap, (nd, j))
        if found is None:
            return INF, []
        path = [found]
        while path[-1] != start:
            path.append(prev[path[-1]])
        return dist[found], path[::-1]

    def metric_path(self, start: int, goals: Iterable[int], pos: dict, origin=(0.0, 0.0), target=None,
                    virtual_pass: float | None = None) -> tuple[float, list[int]]:
        """Like :meth:`shortest_path`, but an arc costs its hop cost plus the
        length, in metres, of the way through it: from ``origin`` (the robot)
        through a point of each shared edge crossed (its midpoint; on an edge
        with one virtual end, the point ``virtual_pass`` from its real
        landmark) to ``target`` (the goal's position, when known).  Two ways
        of the same hop count then differ by their length, so a robot between
        them does not swing from one to the other as it moves.  Blocked arcs
        make the cost infinite, as in :meth:`shortest_path`."""
        goals = set(goals)
        if not goals:
            return INF, []

        tgt = None if target is None else tuple(target)
        # a node is (region, the edge it was entered by): the way so far ends on that edge's point
        start_node = (start, None)
        point = {start_node: tuple(origin)}
        dist = {start_node: 0.0}
        prev: dict = {}
        heap = [(0.0, 0, start_node)]
        tick = 1
        done = set()
        best = (INF, None)
        while heap:
            d, _, node = heapq.heappop(heap)
            if node in done:
                continue
            done.add(node)
            if d >= best[0] and best[1] is not None:
                break
            i, _ = node
            here = point[node]
            if i in goals:
                total = d + (0.0 if tgt is None else math.hypot(tgt[0] - here[0], tgt[1] - here[1]))
                if total < best[0] or best[1] is None:
                    best = (total, node)
                continue
            for j, c, e in self.adj[i]:
                if e[0] not in pos or e[1] not in pos:
                    continue
                q = crossing_point(e, pos, virtual_pass)
                nxt = (j, frozenset(e))
                nd = d + c + math.hypot(q[0] - here[0], q[1] - here[1])
                if nxt not in dist or nd < dist[nxt]:
                    dist[nxt], prev[nxt], point[nxt] = nd, node, q
                    heapq.heappush(heap, (nd, tick, nxt))
                    tick += 1
        if best[1] is None:
            return INF, []
        node, path = best[1], []
        while node is not None:
            path.append(node[0])
            node = prev.get(node)
        return best[0], path[::-1]

    def shared_edge(self, i: int, j: int) -> tuple:
        for k, _, e in self.adj[i]:
            if k == j:
                return e
        raise KeyError((i, j))


def crossing_point(edge: tuple, pos: dict, virtual_pass: float | None = None) -> tuple[float, float]:
    """Where the way crosses ``edge``: its midpoint; on an edge with one
    virtual end, the point ``virtual_pass`` from its real landmark towards the
    virtual one, rather than the far midpoint (the virtual circle lies beyond
    the walls of a bounded room)."""
    a, b = edge
    (ax, ay), (bx, by) = pos[a], pos[b]
    if virtual_pass is not None and is_virtual(a) != is_virtual(b):
        (rx, ry), (vx, vy) = ((bx, by), (ax, ay)) if is_virtual(a) else ((ax, ay), (bx, by))
        L = math.hypot(vx - rx, vy - ry)
        k = min(virtual_pass, 0.5 * L) / max(L, 1e-9)
        return rx + k * (vx - rx), ry + k * (vy - ry)
    return 0.5 * (ax + bx), 0.5 * (ay + by)


def left_right(region: tuple, edge: tuple, pos: dict) -> tuple:
    """(left, right) landmarks of ``edge`` for a robot leaving ``region``
    across it: with w the region's third vertex, if w is left of u->v the
    robot, moving away from w, has v on its left."""
    u, v = edge
    w = next(x for x in region if x != u and x != v)
    if orient(pos[u], pos[v], pos[w]) > 0:
        return v, u
    return u, v


def enlarge(tri: Triangulation, robot=(0.0, 0.0), count: int = 8, margin: float = 1.0) -> Triangulation:
    """A copy of the map enlarged with ``count`` virtual landmarks on a circle
    around the map and the robot (Fig. 12).  Every real edge is fixed, so the
    real regions are kept; the virtual ones are made by the same incremental
    algorithm."""
    big = tri.copy()
    big.fixed |= big.edges()
    pts = [big.pos[v] for v in big.vertices] + [tuple(robot)]
    cx = sum(p[0] for p in pts) / len(pts)
    cy = sum(p[1] for p in pts) / len(pts)
    rad = max(math.hypot(p[0] - cx, p[1] - cy) for p in pts)
    rad = 1.5 * rad + margin
    for k in range(count):
        a = 2.0 * math.pi * (k + 0.5) / count
        big.insert(VirtualLandmark(k), (cx + rad * math.cos(a), cy + rad * math.sin(a)))
    return big


def exit_edge(tri: Triangulation, heading: float, positions: dict | None = None):
    """The edge of the robot's region that the ray from the robot (the
    origin) along ``heading`` leaves it through, as a frozenset; None when
    the robot is in no region."""
    t, _ = tri.locate((0.0, 0.0))
    if t is None:
        return None
    pos = tri.pos if positions is None else positions
    ux, uy = math.cos(heading), math.sin(heading)
    region = tri.tris[t]
    best = None
    for i in range(3):
        u, v = region[i], region[(i + 1) % 3]
        if u not in pos or v not in pos:
            continue
        (ax, ay), (bx, by) = pos[u], pos[v]
        ex, ey = bx - ax, by - ay
        den = ux * ey - uy * ex
        if abs(den) < 1e-12:
            continue
        s = (ax * ey - ay * ex) / den      # distance along the ray
        w = (ax * uy - ay * ux) / den      # fraction along the edge
        if s > 0.0 and -1e-9 <= w <= 1.0 + 1e-9 and (best is None or s < best[0]):
            best = (s, frozenset((u, v)))
    return None if best is None else best[1]


def start_region(g: TopoGraph, pos: dict, crossed: tuple | None = None, margin: float = 1.0) -> int | None:
    """The robot's region: the one its position (the origin) lies in, except
    just after it crossed the edge ``crossed`` = (left, right) (leaving left
    on its left): within ``margin`` of that edge it is in the region beyond
    it, whatever the point test says.  The robot's position and the
    landmarks' are estimates: at an edge the test falls either way, and
    the route from the region it left goes back across the edge it just
    crossed (the robot went to and fro across a long diagonal edge)."""
    start = g.region_of_point((0.0, 0.0))
    if crossed is None or len(crossed) != 2:
        return start
    left, right = crossed
    if left not in pos or right not in pos:
        return start
    if Point(0.0, 0.0).distance(LineString([pos[left], pos[right]])) > margin:
        return start
    edge = frozenset((left, right))
    for i, r in enumerate(g.regions):
        if set(r) >= edge:
            w = next(x for x in r if x not in edge)
            if w in pos and orient(pos[left], pos[right], pos[w]) > 0:  # beyond the edge (see left_right)
                return i
    return start


def diverting_target(tri: Triangulation, target: Hashable, blocked: Iterable[frozenset] = (),
                     visible: Iterable[Hashable] = (), positions: dict | None = None,
                     default_cost: float = 1.0, virtual_cost: float = 100.0, virtual_count: int = 8,
                     virtual_margin: float = 1.0, graph: TopoGraph | None = None,
                     virtual_pass: float | None = 1.0, skip: Iterable[Hashable] = (), metric: bool = False,
                     crossed: tuple | None = None, crossed_margin: float = 1.0, explore: str = "nearest") -> dict:
    """Section 3.4.  Returns one of
    ``{"kind": "edge", "left": a, "right": b}``, ``{"kind": "direction", "heading": rad}``,
    ``{"kind": "landmark", "code": c}``, ``{"kind": "none", "reason": str}``.

    ``positions``: egocentric crisp positions of located landmarks (default
    the triangulation's); ``visible``: landmarks in the current sightings;
    ``skip``: landmarks not to propose when the target is in no region (the
    robot looked from there already); ``metric``: the cheapest path counts
    metres as well as arcs (:meth:`TopoGraph.metric_path`); ``crossed``: the
    edge (left, right) the robot has just crossed (:func:`start_region`);
    ``explore``: which visible landmark to go to when the target is in no
    region and not located (:func:`_visible_landmark`)."""
    pos = tri.pos if positions is None else positions
    blocked = [frozenset(e) for e in blocked]
    g = graph or TopoGraph(tri, blocked, default_cost, virtual_cost)
    goals = g.regions_with(target)
    if not goals:
        return _visible_landmark(target, visible, pos, skip, blocked, explore)
    start = start_region(g, pos, crossed, crossed_margin)
    if start is not None:
        if start in goals:
            return {"kind": "landmark", "code": target}
        cost, path = (g.metric_path(start, goals, pos, target=pos.get(target), virtual_pass=virtual_pass)
                      if metric else g.shortest_path(start, goals))
        if math.isfinite(cost) and len(path) >= 2:
            e = g.shared_edge(path[0], path[1])
            left, right = left_right(g.regions[path[0]], e, pos)
            return {"kind": "edge", "left": left, "right": right}
    # robot in no region, or every path blocked: virtual regions (Fig. 12)
    big = enlarge(tri, (0.0, 0.0), virtual_count, virtual_margin)
    gb = TopoGraph(big, blocked, default_cost, virtual_cost)
    start = start_region(gb, big.pos, crossed, crossed_margin)
    if start is None:
        return {"kind": "none", "reason": "robot outside even the enlarged map"}
    goals = gb.regions_with(target)
    if start in goals:
        return {"kind": "landmark", "code": target}
    cost, path = (gb.metric_path(start, goals, big.pos, target=big.pos.get(target), virtual_pass=virtual_pass)
                  if metric else gb.shortest_path(start, goals))
    if not math.isfinite(cost) or len(path) < 2:
        return {"kind": "none", "reason": "every route to the target is blocked"}
    e = gb.shared_edge(path[0], path[1])
    if is_virtual(e[0]) or is_virtual(e[1]):
        px, py = crossing_point(e, big.pos, virtual_pass)
        return {"kind": "direction", "heading": math.atan2(py, px)}
    left, right = left_right(gb.regions[path[0]], e, big.pos)
    return {"kind": "edge", "left": left, "right": right}


def clear_way(goal, blocked: Iterable[frozenset], pos: dict, margin: float = 0.5, segments=()) -> bool:
    """Does the straight way from the robot (the origin) to ``goal`` cross
    no ``blocked`` edge with both ends located, each lengthened by
    ``margin`` at both ends (a wall reaches its landmarks' boxes, and the
    robot has a width), and none of the ``segments`` (x1, y1, x2, y2; a
    closed wall end's continuation), lengthened by ``margin`` at its far end?"""
    for x1, y1, x2, y2 in segments:
        L = math.hypot(x2 - x1, y2 - y1)
        if L > 0.0 and _crosses((0.0, 0.0), goal, (x1, y1), (x2 + (x2 - x1) / L * margin, y2 + (y2 - y1) / L * margin)):
            return False
    for e in blocked:
        if len(e) != 2:
            continue
        a, b = tuple(e)
        if a not in pos or b not in pos:
            continue
        (ax, ay), (bx, by) = pos[a], pos[b]
        L = math.hypot(bx - ax, by - ay)
        if L <= 0.0:
            continue
        ux, uy = (bx - ax) / L * margin, (by - ay) / L * margin
        if _crosses((0.0, 0.0), goal, (ax - ux, ay - uy), (bx + ux, by + uy)):
            return False
    return True


def _crosses(p, q, a, b) -> bool:
    """Do the segments pq and ab cross (touching ends excluded)?"""
    def side(o, u, v):
        return (u[0] - o[0]) * (v[1] - o[1]) - (u[1] - o[1]) * (v[0] - o[0])
    return side(p, q, a) * side(p, q, b) < 0 and side(a, b, p) * side(a, b, q) < 0


def _visible_landmark(target, visible, pos, skip=(), blocked=(), explore: str = "nearest") -> dict:
    """Target in no region: head for a visible landmark -- the one nearest
    the target's estimated position if it is located, else (``explore``)
    the nearest one or the farthest one (a search: the farthest goes where
    the most is new to see) --
    that is not in ``skip`` (the robot looked from there already, or gave
    up on it) and whose straight way from the robot crosses no ``blocked``
    edge (a known linear obstacle)."""
    visible = list(visible)
    skip = set(skip)
    walls = [(pos[a], pos[b]) for a, b in (tuple(e) for e in blocked if len(e) == 2) if a in pos and b in pos]
    vis = [v for v in visible if v in pos and v != target and v not in skip
           and not any(_crosses((0.0, 0.0), pos[v], a, b) for a, b in walls)]
    if not vis:
        if target in visible and target in pos:  # only the target itself is in sight: head for it
            return {"kind": "landmark", "code": target}
        return {"kind": "none", "reason": "target in no region and no landmark in sight to go to"}
    ref = pos.get(target, (0.0, 0.0))
    sign = -1.0 if explore == "farthest" and target not in pos else 1.0
    vis.sort(key=lambda v: (sign * math.hypot(pos[v][0] - ref[0], pos[v][1] - ref[1]), repr(v)))
    return {"kind": "landmark", "code": vis[0]}
