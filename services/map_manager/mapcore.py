"""The Map Manager's core (paper sections 3 and 5.1), without any I/O.

:class:`MapCore` ties together the fuzzy beta-coefficient network
(:mod:`.beta`), the triangulated regions (:mod:`.triangulation`) and the
topological graph with its diverting targets (:mod:`.topo`).  The service
wrapper feeds it one viewframe at a time (:meth:`MapCore.update`) and asks it
questions.  All locations are egocentric: x forward, y left, headings in
radians counter-clockwise, 0 straight ahead; distance and heading are fuzzy.
"""
from __future__ import annotations

import math
import time
from typing import Hashable

import numpy as np

from services.core.fuzzy import Fuzzy
from services.map_manager.beta import (
    DEFAULT_MARGIN,
    DEFAULT_PHI_SAMPLES,
    UNLOCATED,
    BetaNetwork,
    loc_center_xy,
    loc_to_fuzzy,
)
from services.core import plan as waypath
from services.core.robot import box_half_side
from services.core.walls import bump_walls as find_bump_walls, explained, seg_dist
from services.map_manager.topo import TopoGraph, clear_way, diverting_target, exit_edge
from services.map_manager.triangulation import FastCheck, Triangulation, quality

DEFAULTS: dict = {
    "lam": 0.2,  # eq. (3)
    "beta": 1.0,  # eq. (3)
    "margin": DEFAULT_MARGIN,  # safety margin of the beta-vector alpha-cuts (see beta.box_margin)
    "phi_samples": DEFAULT_PHI_SAMPLES,
    "prefer_sighted": False,  # True: a sighted landmark keeps its sighting
    "rel_tol": 1e-3,  # an estimate must be this much less imprecise to replace another
    "min_landmarks": 4,  # the map starts with four located landmarks (3.3)
    "col_hysteresis": 0.1,  # re-optimise when a flip would gain more collinearity than this (below, noise decides)
    "repair": True,  # try a local repair of noise-broken hull constraints before rebuilding
    "flip_tolerance": 0.03,  # sine of the angle a region may turn over (noise) before the map is rebuilt
    "full_check_every": 25,  # updates between full constraint checks (the paper's periodic check)
    "beta_from_computed": False,  # create beta-units from computed locations too (default: sightings only)
    "retry_improvement": 0.9,  # retry a refused configuration when its imprecision drops below this factor
    "retry_every": 10,  # ... and at most once in this many updates
    "max_new_units": 0,  # most beta-units created per update (0: no limit)
    "default_cost": 1.0,
    "virtual_cost": 100.0,
    "virtual_count": 8,
    "virtual_margin": 1.0,
    "virtual_pass": 1.0,  # a direction target passes the real landmark of a virtual edge this close, m
    "route_metric": True,  # the cheapest path to the target counts metres as well as arcs (topo.TopoGraph.metric_path)
    "crossed_margin": 1.0,  # m: within this of the edge it just crossed, the robot is beyond it (topo.start_region)
    "explore": "nearest",  # target in no region and not located: the visible landmark to go to (nearest, farthest)
    "shortcut_margin": 0.5,  # m: a shortcut to the target passes a known wall's ends by at least this (topo.clear_way)
    "route": "metric",  # once a wall is known and the target located: the shortest way round the located landmarks
                        # and known walls, the unknown taken as free (beyond the paper), or "topological": the paper's
                        # route over the regions (3.4)
    "route_grow": 0.45,  # m: the metric route keeps the robot's centre this far from a landmark's box or a wall
    "route_reach": 20.0,  # m: obstacles farther than this are left out of the metric route
    "route_bumps": "blocked",  # the metric route goes round the bumped points the Visual Memory remembers too:
                           # True always, "blocked" for route_bumps_hold_s after a request saying the way was
                           # blocked, False never ("blocked" with the Visual Memory's independent odometry steps
                           # and the Rescuer's progress check: README, 25 December)
    "route_bumps_hold_s": 60.0,  # s: ... how long after a blocked request ("blocked")
    "route_bump_grow": 0.5,  # m: ... grown by this (the robot's diameter, as the Pilot grows them)
    "route_bump_shadow": 1.5,  # m: ... and a bump no landmark's box or known wall explains goes on this far behind
                               # itself, away from where the robot bumped it (MapCore.bump_obstacles; 0: a point,
                               # as before 25 December: README)
    "route_bump_explained": 0.3,  # m: ... a bump this near a located landmark's box or a known wall is on it
    "bump_walls": False,  # the metric route goes round walls found by bumping alone: rows of remembered bumps off
                          # every landmark's box and known wall, beside a located landmark (bump_wall_near),
                          # lengthened at both ends (services/core/walls.py); measured, a mixed result: off (README)
    "bump_wall_tol": 0.12,  # m: a bump this near a row's line is on it
    "bump_wall_min_points": 3,  # bumps in a row
    "bump_wall_min_span": 0.5,  # m: ... spanning at least this
    "bump_wall_max_gap": 1.0,  # m: ... consecutive ones at most this far apart along it
    "bump_wall_extend": 2.0,  # m: a wall goes on this far beyond the bumps at each end, up to a located landmark
    "bump_wall_near": 1.0,  # m: ... and a row must pass this near a located landmark's box, the target's not (None: anywhere)
    "close_ends": True,  # a known wall's end the robot was blocked at is closed: the metric route and the shortcut
                         # then go round its other end (beyond the paper; see MapCore.close_end)
    "close_reach": 1.5,  # m: ... blocked within this of the end landmark's box
    "close_along": 1.0,  # m: ... and no farther than this inside the wall's end along its line (or beyond it)
    "close_gap": 0.8,  # m: ... and a remembered bump shows something in the way past the end: this near its box
    "close_extend": 6.0,  # m: a closed end is the wall going on this far beyond its landmark (up to another's box)
    "close_most": 8,  # closed ends remembered at most (the oldest forgotten first)
}


def _json_code(c):
    return c if isinstance(c, (int, str, float)) else repr(c)


class MapCore:
    """Map Manager library facade.

    ``params`` overrides :data:`DEFAULTS`."""

    def __init__(self, params: dict | None = None, half_side=None):
        self.p = dict(DEFAULTS)
        if params:
            unknown = set(params) - set(DEFAULTS)
            if unknown:
                raise ValueError(f"unknown MapCore parameters: {sorted(unknown)}")
            self.p.update(params)
        if self.p["route"] not in ("topological", "metric"):
            raise ValueError(f"MapCore route must be 'topological' or 'metric', not {self.p['route']!r}")
        if self.p["route_bumps"] not in (True, False, "blocked"):
            raise ValueError(f"MapCore route_bumps must be true, false or 'blocked', not {self.p['route_bumps']!r}")
        if self.p["explore"] not in ("nearest", "farthest"):
            raise ValueError(f"MapCore explore must be 'nearest' or 'farthest', not {self.p['explore']!r}")
        p = self.p
        self.half_side = half_side or (lambda code: box_half_side())  # half the side of a landmark's box, m
        self.net = BetaNetwork(p["lam"], p["beta"], tuple(p["margin"]), p["phi_samples"], p["prefer_sighted"],
                               p["rel_tol"])
        self.tri = Triangulation()
        self.blocked: set[frozenset] = set()
        self.bumps: list[tuple[float, float]] = []  # egocentric bumped points (the Visual Memory's), for the metric route
        self.bump_normals: list[float | None] = []  # ... the heading from the robot to each when it bumped (or None)
        self.closed: list[tuple[Hashable, Hashable]] = []  # (end, other end) of walls closed at that end, oldest first
        self._walls_answered: set[frozenset] = set()  # the walls known when the last diverting target was answered
        self.last_closed: tuple | None = None  # the end the last answer closed
        self.sighted: list[Hashable] = []
        self.pos: dict[Hashable, tuple[float, float]] = {}
        self._loc_cache: dict | None = None
        self._check: FastCheck | None = None
        self._graph: TopoGraph | None = None
        self._graph_key = None
        self._todo: list[tuple[tuple, Hashable]] = []
        self._refused_at: dict[tuple, int] = {}
        self.counters = {"updates": 0, "rebuilds": 0, "reoptimisations": 0, "insertions": 0,
                         "map_starts": 0, "repairs": 0, "full_checks": 0, "violations": 0, "dropped_unlocated": 0,
                         "ends_closed": 0}
        self.last_violations: list[str] = []
        self.timing = {"update_ms": 0.0, "propagate_ms": 0.0, "map_ms": 0.0, "beta_ms": 0.0}

    # ------------------------------------------------------------- updating
    def update(self, sightings: dict) -> None:
        """One viewframe: ``sightings`` maps landmark code -> (distance, heading)
        fuzzy numbers (seen by Vision or remembered by the Visual Memory).

        Activates the object-units, propagates through the beta-units to a
        fixed point (3.1, 3.2.2), updates the regions with the located
        landmarks (3.3) and creates the twin beta-units of new adjacent
        regions (eq. 1)."""
        t0 = time.perf_counter()
        self.counters["updates"] += 1
        self.sighted = list(sightings)
        self._loc_cache = None
        self.net.activate(sightings)
        t1 = time.perf_counter()
        self.net.propagate()
        t2 = time.perf_counter()
        src = self.net.source[: self.net.n_obj]
        li = np.nonzero(src != UNLOCATED)[0]
        xy = loc_center_xy(self.net.est[li]).tolist()
        codes = self.net.codes
        self.pos = {codes[i]: (p[0], p[1]) for i, p in zip(li.tolist(), xy)}
        self._maintain_map()
        t3 = time.perf_counter()
        self._create_beta_units()
        t4 = time.perf_counter()
        self.timing = {"update_ms": 1e3 * (t4 - t0), "propagate_ms": 1e3 * (t2 - t1), "map_ms": 1e3 * (t3 - t2),
                       "beta_ms": 1e3 * (t4 - t3)}

    def _fixed_for(self, pts) -> set[frozenset]:
        return {e for e in self.blocked if all(v in pts for v in e)}

    def _rebuild(self) -> None:
        self.tri.build(self.pos, self._fixed_for(self.pos))
        self.counters["rebuilds"] += 1

    def _maintain_map(self) -> None:
        tri, pos = self.tri, self.pos
        if not tri.tris:
            if len(pos) >= self.p["min_landmarks"]:
                tri.build(pos, self._fixed_for(pos))
                self.counters["map_starts"] += 1
            return
        members = tri.vertices | set(tri.pending)
        missing = [c for c in members if c not in pos]
        new = [c for c in pos if c not in members]
        if new:
            if missing:
                # only located landmarks take part (3.3): rebuild without them
                self.counters["dropped_unlocated"] += len(missing)
                self._rebuild()
                return
            for c in sorted(new, key=_order):
                tri.pos.update(pos)
                tri.insert(c, pos[c])
                self.counters["insertions"] += 1
        else:
            tri.pos.update(pos)
        if missing:
            return  # constraints only checkable over located landmarks
        if self._check is None or self._check.version != tri.version:
            self._check = FastCheck(tri)
        bad, ncol = self._check.run(pos, self.p["col_hysteresis"], self.p["flip_tolerance"])
        if self.counters["updates"] % max(1, int(self.p["full_check_every"])) == 0:
            self.counters["full_checks"] += 1
            full = [v for v in tri.violations(pos, hysteresis=self.p["col_hysteresis"], tolerance=self.p["flip_tolerance"])
                    if not v.startswith("low")]
            bad = bad + full
        if bad or (self._check.strict and self.p["repair"]):
            # try the local repair first (also for breaks within the tolerance,
            # which are not worth a rebuild); rebuild if breaks beyond it remain
            if bad:
                self.last_violations = bad
                self.counters["violations"] += 1
            if self.p["repair"] and tri.repair() > 0:
                self._check = FastCheck(tri)
                bad, ncol = self._check.run(pos, self.p["col_hysteresis"], self.p["flip_tolerance"])
                self.counters["repairs"] += 1
            if bad:
                self._rebuild()
                return
        if ncol:  # low collinearity broken: re-optimise the pairs concerned (Fig. 10's step)
            tri.flip_edges(self._check.flagged, self.p["col_hysteresis"])
            self.counters["reoptimisations"] += 1

    def _create_beta_units(self) -> None:
        """Twin beta-units ABC/D and ACD/B for each pair of adjacent regions."""
        tri, net = self.tri, self.net
        if tri.added:
            # new adjacent pairs involve at least one new region
            todo = []
            seen = set()
            tris, half = tri.tris, tri.half
            for t in tri.added:
                r1 = tris.get(t)
                if r1 is None:
                    continue
                for a, b in ((r1[0], r1[1]), (r1[1], r1[2]), (r1[2], r1[0])):
                    t2 = half.get((b, a))
                    if t2 is None or (min(t, t2), max(t, t2)) in seen:
                        continue
                    seen.add((min(t, t2), max(t, t2)))
                    r2 = tris[t2]
                    d = Triangulation._third(r2, a, b)
                    c = Triangulation._third(r1, a, b)
                    for abc, x in ((r1, d), (r2, c)):
                        if not net.has_unit(abc, x):
                            todo.append((abc, x))
            tri.added.clear()
            known = {net.key(*cfg) for cfg in self._todo}
            self._todo += [cfg for cfg in todo if net.key(*cfg) not in known]
        if not self._todo:
            return
        # the four landmarks must be in this viewframe's sightings (3.1: "when
        # the robot has four landmarks in its viewframe"), or located at all
        # with beta_from_computed; their sightings are used, not estimates
        # that other beta-units may have computed
        src, sighted = net.source, net.sighted
        from_computed = self.p["beta_from_computed"]
        ready, keep = [], []
        for abc, t in self._todo:
            if net.has_unit(abc, t):
                continue
            ids = [net.index[c] for c in (*abc, t)]
            if all(i in sighted for i in ids) or (from_computed and all(src[i] != UNLOCATED for i in ids)):
                key = net.key(abc, t)
                if key in net.refused:
                    last = self._refused_at.get(key, -10**9)
                    now = float(net.imp[ids].sum())
                    if (self.counters["updates"] - last < self.p["retry_every"]
                            or now >= net.refused[key][1] * self.p["retry_improvement"]):
                        keep.append((abc, t))
                        continue
                ready.append((abc, t))
            else:
                keep.append((abc, t))
        cap = int(self.p["max_new_units"])
        if cap > 0 and len(ready) > cap:  # bound an update's latency; the rest wait
            keep += ready[cap:]
            ready = ready[:cap]
        if ready:
            locs = np.stack([np.stack([net.sight_locs[sighted[net.index[c]]] if net.index[c] in sighted
                                       else net.est[net.index[c]] for c in (*abc, t)]) for abc, t in ready])
            res = net.create_units(ready, locs)
            for cfg, (ok, _) in zip(ready, res):
                if not ok:
                    keep.append(cfg)
                    self._refused_at[net.key(*cfg)] = self.counters["updates"]
        self._todo = keep

    # ------------------------------------------------------------ questions
    def locations(self) -> dict:
        """Fuzzy egocentric (distance, heading) of every located landmark."""
        if self._loc_cache is None:
            net = self.net
            src = net.source[: net.n_obj]
            self._loc_cache = {net.codes[i]: loc_to_fuzzy(net.est[i]) for i in np.nonzero(src != UNLOCATED)[0].tolist()}
        return self._loc_cache

    def locate(self, code: Hashable) -> tuple[Fuzzy, Fuzzy] | None:
        loc = self.net.location(code)
        return None if loc is None else loc_to_fuzzy(loc)

    def imprecision(self, code: Hashable) -> float | None:
        """Equation (3) of the current estimate of ``code``."""
        i = self.net.index.get(code)
        if i is None or self.net.source[i] == UNLOCATED:
            return None
        return float(self.net.imp[i])

    def block_edge(self, a: Hashable, b: Hashable) -> None:
        """The Pilot reports an obstacle between landmarks a and b: the edge is
        kept in the map (constraint 5) and its arc costs infinity."""
        e = frozenset((a, b))
        if len(e) != 2:
            return
        self.blocked.add(e)
        self.tri.fixed.add(e)
        verts = self.tri.vertices
        if a in verts and b in verts and not self.tri.has_edge(a, b):
            self.tri.enforce_edge(a, b)
            self.tri.optimise()
        self._graph = None

    def graph(self) -> TopoGraph:
        key = (self.tri.version, len(self.blocked))
        if self._graph is None or self._graph_key != key:
            self._graph = TopoGraph(self.tri, self.blocked, self.p["default_cost"], self.p["virtual_cost"])
            self._graph_key = key
        return self._graph

    def diverting_target(self, target: Hashable, avoid=(), toward: float | None = None, skip=(),
                         crossed: tuple | None = None, shortcut: bool = False, bumps: bool = False,
                         blocked_way: bool = False) -> dict:
        """Section 3.4: edge to cross, direction, landmark to approach or none.

        ``avoid``: edges the robot failed to cross lately, and ``toward``: an
        egocentric heading along which it failed to make progress (the edge
        of its region that way): both are treated as blocked for this answer
        only (paper 5.4: "in case the current diverting target cannot be
        reached ... ask for a new diverting target").  ``skip``: landmarks
        not to propose when the target is in no region (the robot looked from
        there already).  ``crossed``: the edge (left, right) the robot has
        just crossed, to the region beyond it (:func:`topo.start_region`).
        ``shortcut``: the target itself when it is located and the straight
        way to it crosses no blocked edge (:func:`topo.clear_way`).  ``bumps``:
        the metric route goes round the remembered bumps too (with
        ``route_bumps`` true it always does).  ``blocked_way``: the request
        says the way ahead was blocked (:meth:`close_end`)."""
        self.last_closed = self.close_end(target) if blocked_way and self.p["close_ends"] else None
        self._walls_answered = set(self.blocked)
        blocked = set(self.blocked) | {frozenset(e) for e in avoid if len(set(e)) == 2}
        if toward is not None and self.tri.tris:
            e = exit_edge(self.tri, toward, self.pos)
            if e is not None:
                blocked.add(e)
        avoided = sorted(tuple(sorted(e, key=_order)) for e in blocked - self.blocked)
        closures = self.closure_walls()
        r = None
        if shortcut and target in self.pos and clear_way(self.pos[target], blocked, self.pos,
                                                         float(self.p["shortcut_margin"]), closures):
            r = {"kind": "landmark", "code": target}
        elif self.p["route"] == "metric" and target in self.pos:
            r = self._metric(target, blocked, bumps or self.p["route_bumps"] is True, closures)
        if r is None:
            r = self._diverting(target, blocked, cached_graph=not avoided, skip=tuple(skip), crossed=crossed)
        if avoided:
            r["avoided"] = avoided
        return r

    def _metric(self, target, blocked: set, bumps: bool = False, closures=()) -> dict | None:
        """Beyond the paper: the shortest way to the located ``target`` round
        the located landmarks' boxes and the ``blocked`` edges with both ends
        located (walls), grown by ``route_grow``, the unknown taken as free
        (as a planner in an unknown world does, D* Lite's freespace
        assumption): the target itself when the straight way is free, else
        the direction of the way's first leg; round the remembered bumps too
        when ``bumps`` (grown by ``route_bump_grow``), and round the closed
        ends' ``closures`` (:meth:`closure_walls`).  None (the paper's
        route) while no wall is known, or when no way exists."""
        grow, pos = float(self.p["route_grow"]), self.pos
        walls = [tuple(e) for e in blocked if len(e) == 2 and all(v in pos for v in e)]
        found = self.bump_walls([(*pos[a], *pos[b]) for a, b in walls], target)
        if not walls and not found:
            return None
        circles = [(x, y, self.half_side(c) + grow) for c, (x, y) in pos.items() if c != target]
        capsules = ([(*pos[a], *pos[b], grow) for a, b in walls] + [(*w, grow) for w in found]
                    + [(*w, grow) for w in closures])
        most = waypath.MOST
        if bumps:
            points, shadows = self.bump_obstacles(target, [(*pos[a], *pos[b]) for a, b in walls] + list(found)
                                                  + list(closures))
            circles += points
            capsules += shadows
            # the shadows (at most MOST // 2) must not push a wall out of plan()'s nearest capsules
            most = max(most, 2 * len(capsules))
        way = waypath.plan(circles, capsules, pos[target], reach=float(self.p["route_reach"]), most=most)
        if way is None:
            return None
        if way.straight:
            return {"kind": "landmark", "code": target}
        return {"kind": "direction", "heading": way.direction, "reason": "metric route"}

    def bump_obstacles(self, target, walls=()) -> tuple[list, list]:
        """The remembered bumps as the metric route's obstacles: circles
        (x, y, r) and shadows, capsules (x1, y1, x2, y2, r), egocentric, grown
        by ``route_bump_grow``.  A bump on the target's own box is arriving,
        not an obstacle, and is left out.  With ``route_bump_shadow`` > 0, a
        bump farther than ``route_bump_explained`` from every located
        landmark's box (its centre distance less half its side) and known
        wall (segments ``walls``) is the face of something the robot does
        not see (a room wall, a box): it goes on
        ``route_bump_shadow`` behind the bump, away from where the robot
        was when it bumped there (the point's ``bump_normals``; from where it
        is now when that is unknown).  A row of bumps along a room wall then
        bars the space behind it, which a way round its points would pass
        through (the unknown is taken as free, and so would be the far side
        of a wall only bumps show)."""
        pos = self.pos
        bg = float(self.p["route_bump_grow"])
        shadow = float(self.p["route_bump_shadow"])
        tx, ty = pos[target]
        near = 1.5 * self.half_side(target) + 0.35
        normals = self.bump_normals if len(self.bump_normals) == len(self.bumps) else [None] * len(self.bumps)
        keep = [(x, y, n) for (x, y), n in zip(self.bumps, normals) if math.hypot(x - tx, y - ty) > near]
        pts = [(x, y) for x, y, _ in keep]
        if shadow <= 0.0 or not pts:
            return [(x, y, bg) for x, y in pts], []
        expl = float(self.p["route_bump_explained"])
        boxes = [(x, y, self.half_side(c) + expl) for c, (x, y) in pos.items()]
        known = explained(np.asarray(pts, dtype=float), boxes, walls, expl)
        circles, capsules = [], []
        for (x, y, n), e in zip(keep, known):
            if n is None:
                d = math.hypot(x, y)
                n = math.atan2(y, x) if d > 1e-6 else None
            if e or n is None:
                circles.append((x, y, bg))
            else:
                capsules.append((x, y, x + shadow * math.cos(n), y + shadow * math.sin(n), bg))
        most = waypath.MOST // 2  # a bound on the route's graph: the nearest shadows; the others stay points
        if len(capsules) > most:
            capsules.sort(key=lambda k: math.hypot(k[0], k[1]))
            circles += [(x, y, bg) for x, y, *_ in capsules[most:]]
            capsules = capsules[:most]
        return circles, capsules

    def close_end(self, target=None) -> tuple | None:
        """Beyond the paper: the robot, sent round a known wall's end, was
        blocked there (a room wall, or boxes, beside the end landmark: only
        bumps show it, and they are points the way round goes round).  A
        request saying the way was blocked, with the robot within
        ``close_reach`` of the box of an end E of a wall E-O known when the
        last diverting target was answered (a wall reported just now is new,
        not a way that failed), and no farther than ``close_along`` inside
        E along the wall's line, and a remembered bump in the way past E
        (within ``close_gap`` of E's box, off it and off the wall, not on the
        wall's side of E: what the robot ran into there), closes E: the wall
        goes on beyond E (:meth:`closure_walls`), and the routes go round O.  With both ends
        of a wall closed, the older closure is forgotten (the robot must pass
        somewhere).  The target's own box is never an end closed, nor an end
        that another known wall starts from (a junction: the passage past it
        is that wall's, and the line carried on beyond it would cut open
        floor; Table 1's ``class4_walls`` start 1, trial seed 1660740083,
        closed landmark 11 where the walls 8-11 and 11-14 meet).  Returns
        the (E, O) closed, or None.  Anchored to the landmarks, a closure
        does not drift with odometry."""
        pos, reach, along = self.pos, float(self.p["close_reach"]), float(self.p["close_along"])
        best = None
        for e in sorted(self._walls_answered & self.blocked, key=lambda e: sorted(map(_order, e))):
            if len(e) != 2 or not all(v in pos for v in e):
                continue
            a, b = sorted(e, key=_order)
            for end, other in ((a, b), (b, a)):
                axis = self._axis(end, other)
                if end == target or (end, other) in self.closed or axis is None:
                    continue
                if any(end in e2 and e2 != e for e2 in self.blocked):
                    continue  # a junction: another wall goes on from E, and it is what blocks the passage there
                ex, ey, ux, uy = axis
                gap = math.hypot(ex, ey) - self.half_side(end)
                beyond = -ex * ux - ey * uy  # the robot (origin) past E along O->E
                if gap <= reach and beyond >= -along and (best is None or gap < best[0]) \
                        and self._in_the_way_past(end, other):
                    best = (gap, end, other)
        if best is None:
            return None
        _, end, other = best
        self.closed = [c for c in self.closed if c != (other, end)]  # both ends closed: the older opens
        self.closed = (self.closed + [(end, other)])[-max(1, int(self.p["close_most"])):]
        self.counters["ends_closed"] += 1
        return end, other

    def _axis(self, end, other) -> tuple[float, float, float, float] | None:
        """The wall other-end seen from ``end``: its centre and the unit
        vector from ``other`` to it (egocentric); None for a wall of no length."""
        (ex, ey), (ox, oy) = self.pos[end], self.pos[other]
        L = math.hypot(ex - ox, ey - oy)
        return None if L <= 1e-6 else (ex, ey, (ex - ox) / L, (ey - oy) / L)

    def _in_the_way_past(self, end, other) -> bool:
        """Is a remembered bump in the passage past ``end`` of the wall
        other-end: within ``close_gap`` of its box (and over 0.12 m off it:
        not the box itself), over 0.15 m off the wall, and not on the wall's
        side of the box?"""
        if not self.bumps:
            return False
        ex, ey, ux, uy = self._axis(end, other)
        ox, oy = self.pos[other]
        b = np.asarray(self.bumps, dtype=float)
        d = np.hypot(b[:, 0] - ex, b[:, 1] - ey) - self.half_side(end)
        t = (b[:, 0] - ex) * ux + (b[:, 1] - ey) * uy  # past E along O->E
        off = seg_dist(b[:, 0], b[:, 1], ox, oy, ex, ey)
        return bool(np.any((d > 0.12) & (d <= float(self.p["close_gap"])) & (t >= -self.half_side(end)) & (off > 0.15)))

    def closure_walls(self) -> list[tuple[float, float, float, float]]:
        """The closed ends as segments (egocentric): from the end landmark's
        centre ``close_extend`` on along the wall's line, stopped at the box
        of the first located landmark it would run into (the target's
        included).  Only walls still known with both ends located."""
        pos, ext, out = self.pos, float(self.p["close_extend"]), []
        grow = float(self.p["route_grow"])
        for end, other in self.closed:
            if frozenset((end, other)) not in self.blocked or end not in pos or other not in pos:
                continue
            axis = self._axis(end, other)
            if axis is None:
                continue
            ex, ey, ux, uy = axis
            t_end = ext
            for c, (cx, cy) in pos.items():
                if c in (end, other):
                    continue
                t = (cx - ex) * ux + (cy - ey) * uy
                if t > 0.0 and abs((cx - ex) * uy - (cy - ey) * ux) <= self.half_side(c) + grow:
                    t_end = min(t_end, max(0.0, t - self.half_side(c) - grow))  # the nearest grown box it meets
            if t_end > 0.0:
                out.append((ex, ey, ex + t_end * ux, ey + t_end * uy))
        return out

    def bump_walls(self, walls=(), target=None) -> list[tuple[float, float, float, float]]:
        """Walls found by bumping alone (:func:`services.core.walls.bump_walls`)
        among the remembered bumps, off the located landmarks' boxes and the
        known ``walls`` (segments), beside a located landmark but the
        ``target`` when ``bump_wall_near`` is set; none with ``bump_walls`` off."""
        p = self.p
        if not p["bump_walls"] or not self.bumps:
            return []
        lms = {c: (x, y, self.half_side(c)) for c, (x, y) in self.pos.items()}
        return find_bump_walls(self.bumps, lms, walls, tol=float(p["bump_wall_tol"]),
                               min_points=int(p["bump_wall_min_points"]), min_span=float(p["bump_wall_min_span"]),
                               max_gap=float(p["bump_wall_max_gap"]), extend=float(p["bump_wall_extend"]),
                               anchors={c: v for c, v in lms.items() if c != target},
                               near=None if p["bump_wall_near"] is None else float(p["bump_wall_near"]))

    def _diverting(self, target, blocked: set, cached_graph: bool, skip: tuple = (), crossed=None) -> dict:
        if not self.tri.tris:
            return diverting_target(self.tri, target, blocked, self.sighted, self.pos, skip=skip,
                                    explore=self.p["explore"])
        missing = [v for v in self.tri.vertices if v not in self.pos]
        tri = self.tri
        if missing:  # regions with unlocated corners cannot be used geometrically
            tri = self.tri.copy()
            for t, r in list(tri.tris.items()):
                if any(v not in self.pos for v in r):
                    tri._remove(t)
            if not tri.tris:
                return diverting_target(tri, target, blocked, self.sighted, self.pos, skip=skip,
                                        explore=self.p["explore"])
        if tri is self.tri and cached_graph:
            g = self.graph()
        else:
            g = TopoGraph(tri, blocked, self.p["default_cost"], self.p["virtual_cost"])
        return diverting_target(tri, target, blocked, self.sighted, self.pos,
                                self.p["default_cost"], self.p["virtual_cost"], self.p["virtual_count"],
                                self.p["virtual_margin"], graph=g, virtual_pass=self.p["virtual_pass"],
                                skip=skip, metric=bool(self.p["route_metric"]), crossed=crossed,
                                crossed_margin=float(self.p["crossed_margin"]), explore=self.p["explore"])

    def quality(self, codes: list) -> float:
        """q_s = max over triples of 1 - Col (section 5.1), over the located
        landmarks among ``codes``; 0 when fewer than 3."""
        pts = [self.pos[c] for c in dict.fromkeys(codes) if c in self.pos]
        return quality(np.array(pts).reshape(-1, 2))

    def snapshot(self) -> dict:
        """JSON-able map: regions, arcs with costs ("inf" for infinity),
        beta-units (abc, d), refused configurations, blocked edges."""
        g = self.graph()
        regions = [[_json_code(v) for v in r] for r in g.regions]
        arcs = [{"regions": [i, j], "edge": [_json_code(e[0]), _json_code(e[1])],
                 "cost": c if math.isfinite(c) else "inf"} for i, j, e, c in g.arcs]
        units = [{"abc": [_json_code(v) for v in abc], "d": _json_code(d)} for abc, d in self.net.unit_list()]
        return {"regions": regions, "arcs": arcs, "beta_units": units,
                "refused": len(self.net.refused), "refused_total": self.net.counters["beta_refused"],
                "blocked": sorted([sorted(_json_code(v) for v in e) for e in self.blocked], key=repr),
                "located": sorted((_json_code(c) for c in self.pos), key=repr)}

    def stats(self) -> dict:
        """Counters of the network, the triangulation and the core."""
        s = dict(self.counters)
        s.update({f"net_{k}": v for k, v in self.net.counters.items()})
        s.update({f"tri_{k}": v for k, v in self.tri.counters.items()})
        s.update({"object_units": self.net.n_obj, "beta_units": self.net.n_units, "refused_now": len(self.net.refused),
                  "regions": len(self.tri.tris), "located": len(self.pos), "blocked": len(self.blocked)})
        s.update(self.timing)
        return s


def _order(c):
    return (type(c).__name__, c) if isinstance(c, (int, float, str)) else (type(c).__name__, repr(c))
