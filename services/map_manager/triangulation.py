"""Regions of the map: triangles of located landmarks (paper section 3.3).

The set of regions must satisfy the five constraints of 3.3:

1. *low collinearity* -- Col(R) = 1 - alpha beta gamma / (pi/3)^3 (eq. 4),
   optimised pairwise: no two adjacent regions forming a convex quadrilateral
   would be less collinear (lower maximum Col) with the other diagonal;
2. *connectivity* -- the regions sharing edges form one component;
3. *convex hull covering* -- the regions tile the convex hull of the points;
4. *non overlapping* -- no two regions' interiors intersect;
5. *keep obstacles* -- an edge reported as an obstacle is an edge of the map
   and is never flipped away.

The algorithm is the paper's incremental one: a new landmark inside a region
splits it in three (Fig. 8), one outside every region adds all the regions
it makes with the visible hull edges (Fig. 9); then adjacent pairs are
re-optimised by collinearity, i.e. the shared edge is flipped when that
lowers the pair's maximum collinearity (Fig. 10).  Flips are checked
recursively around the new landmark (Lawson's scheme), so the result is
locally optimal.  Obstacle edges are inserted as constrained edges by flipping
the edges they cross.

Points are any hashable landmark ids with crisp positions (the cores of the
fuzzy locations).  Triangles are stored counter-clockwise with a half-edge
map (directed edge -> triangle), which makes adjacency O(1).
"""
from __future__ import annotations

import itertools
import math
from typing import Hashable, Iterable

import numpy as np

PI3_CUBED = (math.pi / 3.0) ** 3
AREA_EPS = 1e-9  # |cross| below this (m^2) counts as collinear


# ---------------------------------------------------------------- geometry
def orient(a, b, c) -> float:
    """Twice the signed area of abc (> 0 counter-clockwise)."""
    return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])


def triangle_angles(p: np.ndarray, q: np.ndarray, r: np.ndarray) -> np.ndarray:
    """The three interior angles (..., 3) of triangles pqr (vectorised)."""
    def ang(o, u, v):
        ux, uy = u[..., 0] - o[..., 0], u[..., 1] - o[..., 1]
        vx, vy = v[..., 0] - o[..., 0], v[..., 1] - o[..., 1]
        return np.abs(np.arctan2(ux * vy - uy * vx, ux * vx + uy * vy))

    return np.stack([ang(p, q, r), ang(q, r, p), ang(r, p, q)], axis=-1)


def collinearity(p, q, r) -> np.ndarray:
    """Col(R) of equation (4): 1 - alpha beta gamma / (pi/3)^3 (vectorised).

    0 for an equilateral triangle, 1 when an angle is 0 (collinear)."""
    a = triangle_angles(np.asarray(p, float), np.asarray(q, float), np.asarray(r, float))
    return 1.0 - np.prod(a, axis=-1) / PI3_CUBED


def col_scalar(p, q, r) -> float:
    """Equation (4) for one triangle (pure Python, for the flip tests)."""
    def ang(o, u, v):
        ux, uy, vx, vy = u[0] - o[0], u[1] - o[1], v[0] - o[0], v[1] - o[1]
        return abs(math.atan2(ux * vy - uy * vx, ux * vx + uy * vy))

    return 1.0 - ang(p, q, r) * ang(q, r, p) * ang(r, p, q) / PI3_CUBED


def quality(points: np.ndarray, exact_limit: int = 60) -> float:
    """q_s = max over triples S' of 1 - Col(S') (section 5.1); 0 below 3 points.

    Exact (all triples, vectorised in chunks of 20,000 so memory stays
    small) up to ``exact_limit`` points; above, the triples are those of each
    point with pairs of its 12 nearest neighbours (the best triangle of a
    large set is a local one), so the result is a lower bound of the exact
    maximum."""
    P = np.asarray(points, dtype=float).reshape(-1, 2)
    n = len(P)
    if n < 3:
        return 0.0
    best = 0.0
    if n <= exact_limit:
        it = itertools.combinations(range(n), 3)
        while True:
            c = np.fromiter(itertools.chain.from_iterable(itertools.islice(it, 20_000)), dtype=np.int64).reshape(-1, 3)
            if not len(c):
                return best
            best = max(best, float(np.max(1.0 - collinearity(P[c[:, 0]], P[c[:, 1]], P[c[:, 2]]))))
    k = min(12, n - 1)
    pairs = np.array(list(itertools.combinations(range(k), 2)))
    for i0 in range(0, n, 64):  # distances in blocks of rows: memory O(64 n)
        rows = np.arange(i0, min(n, i0 + 64))
        dd = (P[rows, None, 0] - P[None, :, 0]) ** 2 + (P[rows, None, 1] - P[None, :, 1]) ** 2
        dd[np.arange(rows.size), rows] = np.inf
        nb = np.argpartition(dd, k - 1, axis=1)[:, :k]
        j, l = nb[:, pairs[:, 0]], nb[:, pairs[:, 1]]
        i = np.broadcast_to(rows[:, None], j.shape)
        best = max(best, float(np.max(1.0 - collinearity(P[i], P[j], P[l]))))
    return best


class Triangulation:
    """A set of counter-clockwise triangles over located landmarks.

    ``pos`` maps id -> (x, y); ``fixed`` holds undirected edges that may not
    be flipped (obstacles, or the real map while virtual landmarks are
    added).  ``col_eps``: a flip must lower the pair's maximum collinearity by
    more than this.
    """

    def __init__(self, col_eps: float = 1e-9):
        self.col_eps = float(col_eps)
        self.pos: dict[Hashable, tuple[float, float]] = {}
        self.tris: dict[int, tuple] = {}
        self.half: dict[tuple, int] = {}  # directed edge (a, b) -> triangle id
        self.bnd: set[tuple] = set()  # directed boundary edges (no twin)
        self.vcount: dict = {}  # vertex -> number of regions it is a corner of
        self._last: int | None = None  # a recent triangle, where point walks start
        self.added: list[int] = []  # ids of triangles added (consumers may clear it)
        self._vcache: tuple[int, frozenset] = (-1, frozenset())
        self.fixed: set[frozenset] = set()
        self.pending: list = []  # points not yet triangulable (fewer than 3 non-collinear)
        self._next = 0
        self.version = 0  # bumped on every structural change
        self.counters = {"inserted_inside": 0, "inserted_edge": 0, "inserted_outside": 0, "flips": 0,
                         "skipped_duplicate": 0}

    # ------------------------------------------------------------- structure
    def copy(self) -> "Triangulation":
        t = Triangulation(self.col_eps)
        t.pos = dict(self.pos)
        t.tris = dict(self.tris)
        t.half = dict(self.half)
        t.bnd = set(self.bnd)
        t.vcount = dict(self.vcount)
        t._last = self._last
        t.fixed = set(self.fixed)
        t.pending = list(self.pending)
        t._next = self._next
        return t

    @property
    def vertices(self) -> frozenset:
        if self._vcache[0] != self.version:
            self._vcache = (self.version, frozenset(self.vcount))
        return self._vcache[1]

    def triangles(self) -> list[tuple]:
        return list(self.tris.values())

    def _add(self, a, b, c) -> int:
        if orient(self.pos[a], self.pos[b], self.pos[c]) < 0:
            b, c = c, b
        t = self._next
        self._next += 1
        self.tris[t] = (a, b, c)
        half, bnd = self.half, self.bnd
        for e in ((a, b), (b, c), (c, a)):
            half[e] = t
            tw = (e[1], e[0])
            if tw in half:
                bnd.discard(tw)
            else:
                bnd.add(e)
        vc = self.vcount
        for v in (a, b, c):
            vc[v] = vc.get(v, 0) + 1
        self._last = t
        self.added.append(t)
        self.version += 1
        return t

    def _remove(self, t: int) -> tuple:
        a, b, c = self.tris.pop(t)
        half, bnd = self.half, self.bnd
        for e in ((a, b), (b, c), (c, a)):
            if half.get(e) == t:
                del half[e]
            bnd.discard(e)
            tw = (e[1], e[0])
            if tw in half:
                bnd.add(tw)
        vc = self.vcount
        for v in (a, b, c):
            vc[v] -= 1
            if vc[v] == 0:
                del vc[v]
        if self._last == t:
            self._last = None
        self.version += 1
        return a, b, c

    @staticmethod
    def _third(tri: tuple, a, b):
        for v in tri:
            if v != a and v != b:
                return v
        raise ValueError("degenerate triangle")

    def has_edge(self, a, b) -> bool:
        return (a, b) in self.half or (b, a) in self.half

    def edges(self) -> set[frozenset]:
        return {frozenset(e) for e in self.half}

    def adjacent_pairs(self) -> list[tuple[tuple, tuple, tuple]]:
        """[(edge (a, b), region 1, region 2)] for each interior edge."""
        out = []
        for (a, b), t in self.half.items():
            t2 = self.half.get((b, a))
            if t2 is not None and t < t2:
                out.append(((a, b), self.tris[t], self.tris[t2]))
        return out

    def boundary(self) -> list[tuple]:
        """Directed boundary edges (interior on their left)."""
        return list(self.bnd)

    # -------------------------------------------------------------- building
    def build(self, points: dict, fixed: Iterable[frozenset] = ()) -> None:
        """Rebuild from scratch: the paper's incremental algorithm over the
        points in a fixed order (by position), then a global optimisation and
        the obstacle edges."""
        self.pos = {k: (float(v[0]), float(v[1])) for k, v in points.items()}
        self.tris.clear()
        self.half.clear()
        self.bnd.clear()
        self.vcount.clear()
        self._last = None
        self.pending = []
        self.version += 1
        self.fixed = {frozenset(e) for e in fixed}
        order = sorted(self.pos, key=lambda k: (self.pos[k][0], self.pos[k][1]))
        for k in order:
            self._insert(k, convex=True)
        for e in list(self.fixed):
            a, b = tuple(e)
            if a in self.pos and b in self.pos and not self.has_edge(a, b):
                self.enforce_edge(a, b)
        self.optimise()

    @classmethod
    def from_triangles(cls, points: dict, triangles: Iterable[tuple], fixed: Iterable = ()) -> "Triangulation":
        """A map with the given regions (e.g. a figure of the paper), as is."""
        t = cls()
        t.pos = {k: (float(v[0]), float(v[1])) for k, v in points.items()}
        for a, b, c in triangles:
            t._add(a, b, c)
        t.fixed = {frozenset(e) for e in fixed}
        return t

    def insert(self, code: Hashable, p) -> str:
        """Insert one landmark (Figs. 8 and 9) and re-optimise (Fig. 10).

        Returns "inside", "edge", "outside", "pending" or "duplicate"."""
        self.pos[code] = (float(p[0]), float(p[1]))
        kind = self._insert(code)
        verts = None
        for e in list(self.fixed):
            if code in e:
                verts = self.vertices if verts is None else verts
                a, b = tuple(e)
                if a in verts and b in verts and not self.has_edge(a, b):
                    self.enforce_edge(a, b)
                    self.optimise()
        return kind

    def _insert(self, code, convex: bool = False) -> str:
        p = self.pos[code]
        if not self.tris:
            self.pending.append(code)
            return self._try_start()
        t, where = self.locate(p, convex=convex)
        if t is not None:  # a landmark at the position of a corner is not inserted
            for v in self.tris[t]:
                q = self.pos[v]
                if abs(q[0] - p[0]) < 1e-9 and abs(q[1] - p[1]) < 1e-9:
                    self.counters["skipped_duplicate"] += 1
                    self.pending.append(code)
                    return "duplicate"
        new: list[int] = []
        if t is not None and where is None:  # strictly inside: Fig. 8
            a, b, c = self._remove(t)
            new = [self._add(a, b, code), self._add(b, c, code), self._add(c, a, code)]
            kind = "inside"
            self.counters["inserted_inside"] += 1
        elif t is not None:  # on edge `where` of t
            a, b = where
            c = self._third(self.tris[t], a, b)
            t2 = self.half.get((b, a))
            self._remove(t)
            new = [self._add(a, code, c), self._add(code, b, c)]
            if t2 is not None:
                d = self._third(self.tris[t2], a, b)
                self._remove(t2)
                new += [self._add(b, code, d), self._add(code, a, d)]
            fe = frozenset((a, b))
            if fe in self.fixed:  # an obstacle edge split by a landmark on it
                self.fixed.discard(fe)
                self.fixed |= {frozenset((a, code)), frozenset((code, b))}
            kind = "edge"
            self.counters["inserted_edge"] += 1
        else:  # outside every region: Fig. 9, all the regions with visible edges
            vis = [e for e in self.boundary() if orient(self.pos[e[0]], self.pos[e[1]], p) < -AREA_EPS]
            if not vis:
                self.pending.append(code)
                return "pending"
            new = [self._add(b, a, code) for a, b in vis]
            kind = "outside"
            self.counters["inserted_outside"] += 1
        self._legalize(code, new)
        if self.pending:
            pend, self.pending = self.pending, []
            for k in pend:
                if k != code:
                    self._insert(k, convex)
        return kind

    def _try_start(self) -> str:
        """First region: three non-collinear pending points."""
        pts = self.pending
        if len(pts) < 3:
            return "pending"
        for i, j, k in itertools.combinations(range(len(pts)), 3):
            if abs(orient(self.pos[pts[i]], self.pos[pts[j]], self.pos[pts[k]])) > AREA_EPS:
                a, b, c = pts[i], pts[j], pts[k]
                rest = [q for q in pts if q not in (a, b, c)]
                self.pending = []
                self._add(a, b, c)
                for q in rest:
                    self._insert(q)
                return "inside"
        return "pending"

    def locate(self, p, convex: bool = False) -> tuple[int | None, tuple | None]:
        """Triangle containing p: (tid, None) strictly inside, (tid, (a, b))
        on edge ab of tid, (None, None) outside every region.

        Walks from a recent triangle towards p across the edge p is beyond;
        if the walk leaves the map and the map is not known to be convex
        (``convex``), or it takes too long, every region is tested."""
        if not self.tris:
            return None, None
        t = self._last if self._last in self.tris else next(iter(self.tris))
        pos, half = self.pos, self.half
        limit = 4 * int(math.sqrt(len(self.tris))) + 64
        for _ in range(limit):
            tri = self.tris[t]
            pa, pb, pc = pos[tri[0]], pos[tri[1]], pos[tri[2]]
            o = (orient(pa, pb, p), orient(pb, pc, p), orient(pc, pa, p))
            k = min(range(3), key=o.__getitem__)
            if o[k] >= -AREA_EPS:
                if min(o) > AREA_EPS:
                    return t, None
                e = min(range(3), key=lambda i: abs(o[i]))
                return t, (tri[e], tri[(e + 1) % 3])
            nb = half.get((tri[(k + 1) % 3], tri[k]))
            if nb is None:
                if convex:
                    return None, None
                break
            t = nb
        return self._locate_all(p)

    def _locate_all(self, p) -> tuple[int | None, tuple | None]:
        ids = np.fromiter(self.tris.keys(), dtype=np.int64, count=len(self.tris))
        tri = list(self.tris.values())
        P = np.array([[self.pos[v] for v in t] for t in tri])  # (T, 3, 2)
        px, py = float(p[0]), float(p[1])
        x0, y0 = P[:, :, 0], P[:, :, 1]
        x1, y1 = np.roll(x0, -1, axis=1), np.roll(y0, -1, axis=1)
        o = (x1 - x0) * (py - y0) - (y1 - y0) * (px - x0)  # (T, 3): edge i = (v_i, v_i+1)
        inside = np.all(o >= -AREA_EPS, axis=1)
        hit = np.nonzero(inside)[0]
        if hit.size == 0:
            return None, None
        strict = hit[np.all(o[hit] > AREA_EPS, axis=1)]
        if strict.size:
            return int(ids[strict[0]]), None
        h = hit[0]
        t = tri[h]
        e = int(np.argmin(np.abs(o[h])))
        return int(ids[h]), (t[e], t[(e + 1) % 3])

    # ---------------------------------------------------------- optimisation
    def _flip_gain(self, a, b) -> tuple[float, tuple | None]:
        """Gain of flipping edge ab (max Col before - after) and the new diagonal."""
        t1 = self.half.get((a, b))
        t2 = self.half.get((b, a))
        if t1 is None or t2 is None or frozenset((a, b)) in self.fixed:
            return 0.0, None
        c = self._third(self.tris[t1], a, b)
        d = self._third(self.tris[t2], a, b)
        pa, pb, pc, pd = self.pos[a], self.pos[b], self.pos[c], self.pos[d]
        # convex quadrilateral a, d, b, c: a and b strictly on both sides of cd
        if not (orient(pc, pd, pa) < -AREA_EPS and orient(pc, pd, pb) > AREA_EPS):
            return 0.0, None
        before = max(col_scalar(pa, pb, pc), col_scalar(pb, pa, pd))
        after = max(col_scalar(pa, pd, pc), col_scalar(pd, pb, pc))
        return before - after, (c, d)

    def _flip(self, a, b) -> tuple:
        t1, t2 = self.half[(a, b)], self.half[(b, a)]
        c = self._third(self.tris[t1], a, b)
        d = self._third(self.tris[t2], a, b)
        self._remove(t1)
        self._remove(t2)
        self._add(a, d, c)
        self._add(d, b, c)
        self.counters["flips"] += 1
        return c, d

    def _legalize(self, code, new: list[int]) -> None:
        """Re-optimise the pairs around a new landmark (Fig. 10), recursively."""
        stack = []
        for t in new:
            if t in self.tris:
                tri = self.tris[t]
                i = tri.index(code)
                stack.append((tri[(i + 1) % 3], tri[(i + 2) % 3]))
        guard = 0
        while stack and guard < 100_000:
            guard += 1
            a, b = stack.pop()
            gain, cd = self._flip_gain(a, b)
            if cd is not None and gain > self.col_eps:
                c, d = self._flip(a, b)
                # the edges of the quadrilateral may now be improvable
                stack.extend([(a, d), (d, b), (b, c), (c, a)])

    def flip_edges(self, edges: Iterable[tuple], hysteresis: float | None = None) -> int:
        """Re-optimise around the given edges only (Fig. 10's pairwise step):
        flip each that still gains more than ``hysteresis``, then check the
        quadrilateral's edges recursively."""
        eps = self.col_eps if hysteresis is None else hysteresis
        stack = list(edges)[::-1]
        flips = guard = 0
        while stack and guard < 100_000:
            guard += 1
            a, b = stack.pop()
            gain, cd = self._flip_gain(a, b)
            if cd is not None and gain > eps:
                c, d = self._flip(a, b)
                flips += 1
                stack.extend([(a, d), (d, b), (b, c), (c, a)])
        return flips

    def optimise(self, hysteresis: float | None = None) -> int:
        """Flip until no adjacent pair can be improved (global re-optimisation).

        Each pass scores every flippable edge at once (vectorised) and flips
        the improving ones, best first, that do not share a region with an
        earlier flip of the pass.  Terminates: every flip lowers the maximum
        collinearity of its pair, so the sorted vector of collinearities
        decreases lexicographically."""
        eps = self.col_eps if hysteresis is None else hysteresis
        flips = 0
        for _ in range(100_000):
            pairs, quads = [], []
            half, pos, tris = self.half, self.pos, self.tris
            for (a, b), t in half.items():
                t2 = half.get((b, a))
                if t2 is None or t > t2 or frozenset((a, b)) in self.fixed:
                    continue
                c = self._third(tris[t], a, b)
                d = self._third(tris[t2], a, b)
                pairs.append((a, b))
                quads.append((pos[a], pos[b], pos[c], pos[d]))
            if not pairs:
                break
            g = _flip_gains(np.array(quads, dtype=float).reshape(-1, 4, 2))
            cand = np.nonzero(g > eps)[0]
            if cand.size == 0:
                break
            touched: set[int] = set()
            did = 0
            for i in cand[np.argsort(-g[cand])].tolist():
                a, b = pairs[i]
                t1, t2 = half.get((a, b)), half.get((b, a))
                if t1 is None or t2 is None or t1 in touched or t2 in touched:
                    continue
                gain, cd = self._flip_gain(a, b)
                if cd is None or gain <= eps:
                    continue
                c, d = self._flip(a, b)
                touched.update((half[(a, d)], half[(d, b)]))
                did += 1
            flips += did
            if not did:
                break
        return flips

    def repair(self, max_steps: int = 1000) -> int:
        """Local repair (all or nothing: on failure the map is left as it was)
        of the breaks that position noise causes at the hull; see
        :meth:`_repair`."""
        saved = (dict(self.tris), dict(self.half), set(self.bnd), dict(self.vcount), self._last, self._next,
                 list(self.added), self.counters["flips"])
        n = self._repair(max_steps)
        if n < 0:
            (self.tris, self.half, self.bnd, self.vcount, self._last, self._next, self.added,
             self.counters["flips"]) = saved
            self.version += 1
        return n

    def _repair(self, max_steps: int = 1000) -> int:
        """Local repair of the breaks that position noise causes at the hull.

        A sliver region on the hull whose apex has crossed its hull edge is
        removed (the apex becomes a hull vertex), and a hull vertex that has
        moved inside its neighbours' chord gets the region with them (Fig. 9
        applied to the hull).  Returns the number of changes, or -1 when a
        break is not of these kinds (the caller then rebuilds)."""
        steps = 0
        while steps < max_steps:
            changed = False
            bverts = {a for a, _ in self.boundary()}
            for t, (a, b, c) in list(self.tris.items()):
                if t not in self.tris or orient(self.pos[a], self.pos[b], self.pos[c]) > AREA_EPS:
                    continue
                bnd = [e for e in ((a, b), (b, c), (c, a)) if (e[1], e[0]) not in self.half]
                if len(bnd) != 1:
                    return -1
                w = self._third((a, b, c), *bnd[0])
                if w in bverts:
                    return -1
                self._remove(t)
                changed = True
                steps += 1
                bverts = {x for x, _ in self.boundary()}
            bnd = self.boundary()
            nxt = {x: y for x, y in bnd}
            for a, b in bnd:
                c = nxt.get(b)
                if c is None or c == a or (a, b) not in self.half or (b, c) not in self.half:
                    continue
                pa, pb, pc = self.pos[a], self.pos[b], self.pos[c]
                if orient(pa, pb, pc) >= -AREA_EPS or self.has_edge(a, c):
                    continue
                if any(_strictly_inside(self.pos[v], pa, pc, pb) for v in self.vertices if v not in (a, b, c)):
                    return -1
                new = self._add(a, c, b)
                self._legalize(b, [new])
                changed = True
                steps += 1
                break
            if not changed:
                break
        return steps

    def enforce_edge(self, u, v) -> bool:
        """Make uv an edge (constrained insertion by flips); uv becomes fixed.

        Fails (returns False) when uv passes through another landmark or
        crosses another fixed edge."""
        self.fixed.add(frozenset((u, v)))
        if self.has_edge(u, v):
            return True
        if u not in self.vertices or v not in self.vertices:
            return False
        pu, pv = self.pos[u], self.pos[v]
        for _ in range(10_000):
            crossing = []
            for (a, b) in self.half:
                if (b, a) not in self.half or _key(a) > _key(b):
                    continue
                if a in (u, v) or b in (u, v):
                    continue
                pa, pb = self.pos[a], self.pos[b]
                o1, o2 = orient(pu, pv, pa), orient(pu, pv, pb)
                o3, o4 = orient(pa, pb, pu), orient(pa, pb, pv)
                if o1 * o2 < 0 and o3 * o4 < 0:
                    crossing.append((a, b))
            if not crossing:
                break
            progressed = False
            for a, b in crossing:
                if frozenset((a, b)) in self.fixed:
                    return False
                if (a, b) not in self.half or (b, a) not in self.half:
                    continue
                t1, t2 = self.half[(a, b)], self.half[(b, a)]
                c = self._third(self.tris[t1], a, b)
                d = self._third(self.tris[t2], a, b)
                pc, pd = self.pos[c], self.pos[d]
                if orient(pc, pd, self.pos[a]) < -AREA_EPS and orient(pc, pd, self.pos[b]) > AREA_EPS:
                    self._flip(a, b)
                    progressed = True
            if not progressed:
                return False
        # a vertex exactly on uv blocks it
        return self.has_edge(u, v)

    # ------------------------------------------------------------- checking
    def violations(self, points: dict | None = None, hysteresis: float = 1e-6, full: bool = True,
                   tolerance: float = 0.0) -> list[str]:
        """The five constraints, checked at ``points`` (default: stored
        positions).  Returns human-readable violations ([] if all hold).

        ``hysteresis``: a flip gaining more collinearity than this breaks
        constraint 1; ``tolerance``: see :meth:`FastCheck.run`."""
        pos = self.pos if points is None else points
        out: list[str] = []
        if not self.tris:
            return out
        tri = list(self.tris.values())
        P = np.array([[pos[v] for v in t] for t in tri], dtype=float)
        area = orient(P[:, 0].T, P[:, 1].T, P[:, 2].T)
        geo, _ = FastCheck(self).run(pos, hysteresis, tolerance)
        out += geo
        nxt = {}
        for a, b in self.boundary():
            if a in nxt:
                out.append(f"non overlapping: boundary vertex {a!r} is pinched")
            nxt[a] = b
        verts = self.vertices
        missing = [k for k in pos if k not in verts and k not in self.pending]
        if missing:
            out.append(f"hull covering: landmarks {missing[:5]!r} are in no region")
        if full:
            total = float(np.sum(np.abs(area))) / 2.0
            hull = _hull_area(np.array([pos[v] for v in verts]))
            if abs(total - hull) > (1e-6 + tolerance) * max(1.0, hull):
                out.append(f"non overlapping / hull covering: regions' area {total:.6g} != hull area {hull:.6g}")
            # connectivity of the region graph
            adj = {t: [] for t in self.tris}
            for (a, b), t in self.half.items():
                t2 = self.half.get((b, a))
                if t2 is not None:
                    adj[t].append(t2)
            seen = set()
            stack = [next(iter(self.tris))]
            while stack:
                t = stack.pop()
                if t in seen:
                    continue
                seen.add(t)
                stack.extend(adj[t])
            if len(seen) != len(self.tris):
                out.append(f"connectivity: {len(self.tris) - len(seen)} region(s) disconnected")
        # low collinearity: no adjacent pair improvable by more than hysteresis
        pairs = self.adjacent_pairs()
        if pairs:
            Q = np.array([[pos[a], pos[b], pos[self._third(t1, a, b)], pos[self._third(t2, a, b)]]
                          for (a, b), t1, t2 in pairs if frozenset((a, b)) not in self.fixed]).reshape(-1, 4, 2)
            if len(Q):
                g = _flip_gains(Q)
                if np.any(g > hysteresis):
                    out.append(f"low collinearity: {int(np.sum(g > hysteresis))} adjacent pair(s) improvable by a flip")
        # keep obstacles
        for e in self.fixed:
            a, b = tuple(e)
            if a in verts and b in verts and not self.has_edge(a, b):
                out.append(f"keep obstacles: obstacle edge {a!r}-{b!r} is not in the map")
        return out


def _key(x):
    return (type(x).__name__, repr(x))


def _flip_gains(Q: np.ndarray) -> np.ndarray:
    """Vectorised flip gain of quadrilaterals Q (E, 4, 2) = a, b, c, d with
    regions abc and bad (edge ab); 0 where the quadrilateral is not convex."""
    a, b, c, d = Q[:, 0], Q[:, 1], Q[:, 2], Q[:, 3]
    o1 = orient(c.T, d.T, a.T)
    o2 = orient(c.T, d.T, b.T)
    convex = (o1 * o2) < -AREA_EPS * AREA_EPS
    before = np.maximum(collinearity(a, b, c), collinearity(b, a, d))
    after = np.maximum(collinearity(a, d, c), collinearity(d, b, c))
    return np.where(convex, before - after, 0.0)


def _hull_area(P: np.ndarray) -> float:
    """Area of the convex hull (Andrew's monotone chain)."""
    if len(P) < 3:
        return 0.0
    pts = sorted(map(tuple, P))
    def half(seq):
        h = []
        for p in seq:
            while len(h) >= 2 and orient(h[-2], h[-1], p) <= 0:
                h.pop()
            h.append(p)
        return h
    lower, upper = half(pts), half(reversed(pts))
    hull = np.array(lower[:-1] + upper[:-1])
    x, y = hull[:, 0], hull[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


class FastCheck:
    """Vectorised per-update check of the geometric constraints.

    Index arrays are built once per structural version of the triangulation;
    each call then only gathers the current positions.  It checks that every
    region is counter-clockwise and non-degenerate and the boundary convex
    (with the half-edge structure this is non-overlap and hull covering),
    and counts adjacent pairs a flip would improve by more than
    ``hysteresis`` (low collinearity).  Connectivity and obstacle edges only
    change with the structure, which :meth:`Triangulation.violations` checks."""

    def __init__(self, tri: Triangulation):
        self.version = tri.version
        self.codes = list(tri.vcount)
        ix = {c: i for i, c in enumerate(self.codes)}
        tris, half, fixed = tri.tris, tri.half, tri.fixed
        self.T = np.array([ix[v] for t in tris.values() for v in t], dtype=np.int64).reshape(-1, 3)
        quads = []
        self.edges: list[tuple] = []
        for (a, b), t in half.items():
            t2 = half.get((b, a))
            if t2 is None or t > t2 or (fixed and frozenset((a, b)) in fixed):
                continue
            r1, r2 = tris[t], tris[t2]
            c = r1[0] if r1[0] != a and r1[0] != b else (r1[1] if r1[1] != a and r1[1] != b else r1[2])
            d = r2[0] if r2[0] != a and r2[0] != b else (r2[1] if r2[1] != a and r2[1] != b else r2[2])
            self.edges.append((a, b))
            quads.append((ix[a], ix[b], ix[c], ix[d]))
        self.Q = np.array(quads, dtype=np.int64).reshape(-1, 4)
        self.flagged: list[tuple] = []
        self.strict = False
        bnd = tri.boundary()
        nxt = {a: b for a, b in bnd}
        self.B = np.array([[ix[a], ix[b], ix[nxt[b]]] for a, b in bnd if b in nxt], dtype=np.int64).reshape(-1, 3)
        self.closed = len(self.B) == len(bnd) and len(nxt) == len(bnd)

    def run(self, pos: dict, hysteresis: float, tolerance: float = 0.0) -> tuple[list[str], int]:
        """(structural violations, number of improvable pairs) at ``pos``.

        ``tolerance``: sine of the angle by which a region may be reversed, or
        the boundary bent inwards, before it counts as a violation (position
        noise makes slivers of nearly collinear landmarks flicker)."""
        P = np.array([pos[c] for c in self.codes], dtype=float).reshape(-1, 2)
        bad: list[str] = []
        self.strict = False  # any region reversed or hull vertex bent in, even within tolerance

        def signed_sine(a, b, c):
            # twice the signed area over the longest edge squared: the
            # sine-like height ratio of the vertex across its opposite edge
            ux, uy, vx, vy = b[:, 0] - a[:, 0], b[:, 1] - a[:, 1], c[:, 0] - a[:, 0], c[:, 1] - a[:, 1]
            cr = ux * vy - uy * vx
            l2 = np.maximum(np.maximum(ux * ux + uy * uy, vx * vx + vy * vy), (vx - ux) ** 2 + (vy - uy) ** 2)
            return cr, cr / np.maximum(l2, 1e-300)

        if len(self.T):
            cr, sn = signed_sine(P[self.T[:, 0]], P[self.T[:, 1]], P[self.T[:, 2]])
            n = int(np.sum((sn < -tolerance) | ((cr <= AREA_EPS) & (tolerance == 0.0))))
            self.strict = bool(np.any(cr <= AREA_EPS))
            if n:
                bad.append(f"non overlapping: {n} region(s) degenerate or reversed")
        if not self.closed:
            bad.append("hull covering: boundary is not a closed polygon")
        elif len(self.B):
            a, b, c = P[self.B[:, 0]], P[self.B[:, 1]], P[self.B[:, 2]]
            # turn at b of the boundary a -> b -> c (interior on the left)
            turn = -_turn(a, b, c)
            self.strict = self.strict or bool(np.any(turn > AREA_EPS))
            if np.any(turn > np.maximum(tolerance * _len(a, b) * _len(b, c), AREA_EPS)):
                bad.append("hull covering: boundary is not convex")
        ncol = 0
        self.flagged = []
        if len(self.Q):
            g = _flip_gains(P[self.Q])
            hit = np.nonzero(g > hysteresis)[0]
            ncol = int(hit.size)
            self.flagged = [self.edges[i] for i in hit[np.argsort(-g[hit])].tolist()]
        return bad, ncol


def _turn(a, b, c):
    return (b[:, 0] - a[:, 0]) * (c[:, 1] - b[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - b[:, 0])


def _len(a, b):
    return np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])


def _strictly_inside(p, a, b, c) -> bool:
    """p strictly inside the counter-clockwise triangle abc."""
    return orient(a, b, p) > AREA_EPS and orient(b, c, p) > AREA_EPS and orient(c, a, p) > AREA_EPS
