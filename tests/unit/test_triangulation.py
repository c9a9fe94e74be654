"""Regions of the map (paper 3.3): eq. (4), the five constraints, Figs. 7-10."""
from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.map_manager.triangulation import Triangulation, collinearity, quality

SETTINGS = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _points(draw_n_min=4, draw_n_max=18):
    coord = st.integers(0, 1000).map(lambda i: i / 100.0)  # landmark positions to the centimetre
    return st.lists(st.tuples(coord, coord), min_size=draw_n_min, max_size=draw_n_max).map(_spread)


def _spread(pts):
    """Drop points closer than 5 cm to an earlier one (landmarks are distinct)."""
    out = []
    for p in pts:
        if all(math.hypot(p[0] - q[0], p[1] - q[1]) > 0.05 for q in out):
            out.append(p)
    return out


def _tri_overlap(P, Q) -> bool:
    """Interiors of two triangles intersect (separating-axis test, strict)."""
    for T1, T2 in ((P, Q), (Q, P)):
        for i in range(3):
            a, b = T1[i], T1[(i + 1) % 3]
            n = np.array([a[1] - b[1], b[0] - a[0]])
            p1, p2 = T1 @ n, T2 @ n
            if p1.max() <= p2.min() + 1e-9 or p2.max() <= p1.min() + 1e-9:
                return False
    return True


def _independent_checks(t: Triangulation, pts: dict) -> None:
    """The constraints checked from scratch, independently of violations()."""
    tris = [np.array([pts[v] for v in tr]) for tr in t.triangles()]
    # non overlapping (pairwise)
    for i, j in itertools.combinations(range(len(tris)), 2):
        assert not _tri_overlap(tris[i], tris[j]), (t.triangles()[i], t.triangles()[j])
    # hull covering: total area equals the hull's, every point is a corner
    area = sum(abs((T[1, 0] - T[0, 0]) * (T[2, 1] - T[0, 1]) - (T[1, 1] - T[0, 1]) * (T[2, 0] - T[0, 0])) / 2 for T in tris)
    from services.map_manager.triangulation import _hull_area

    verts = t.vertices
    assert area == pytest.approx(_hull_area(np.array([pts[v] for v in verts])), rel=1e-6, abs=1e-9)
    assert set(pts) - verts <= set(t.pending)
    # connectivity via shared edges
    tl = [frozenset(tr) for tr in t.triangles()]
    seen, stack = set(), [0]
    while stack:
        i = stack.pop()
        if i in seen:
            continue
        seen.add(i)
        stack += [j for j in range(len(tl)) if j not in seen and len(tl[i] & tl[j]) == 2]
    assert len(seen) == len(tl)


def test_collinearity_values_eq4():
    eq = collinearity(np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.5, math.sqrt(3) / 2]))
    assert eq == pytest.approx(0.0, abs=1e-12)
    right_iso = collinearity(np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([0.0, 1.0]))
    assert right_iso == pytest.approx(1 - 27 / 32)  # (pi/2)(pi/4)(pi/4) / (pi/3)^3 = 27/32
    assert collinearity(np.array([0.0, 0.0]), np.array([1.0, 0.0]), np.array([2.0, 0.0])) == pytest.approx(1.0)


def test_quality_qs():
    eq = [(0.0, 0.0), (2.0, 0.0), (1.0, math.sqrt(3))]
    assert quality(np.array(eq + [(5.0, 0.0), (9.0, 0.1)])) == pytest.approx(1.0)
    assert quality(np.array([(0.0, 0.0), (1.0, 0.0), (2.0, 0.0), (3.0, 0.0)])) == pytest.approx(0.0, abs=1e-12)
    assert quality(np.array([(0.0, 0.0), (1.0, 0.0)])) == 0.0
    # q_s is the best triple: right isosceles -> 27/32
    assert quality(np.array([(0.0, 0.0), (1.0, 0.0), (0.0, 1.0)])) == pytest.approx(27 / 32)


def test_quality_large_set_lower_bound_close():
    rng = np.random.default_rng(3)
    P = rng.uniform(0, 30, (200, 2))
    exact = quality(P[:60])
    approx = quality(P)  # approximate (local triples) above 60 points
    assert quality(P[:60], exact_limit=0) <= exact + 1e-12  # the local triples are a lower bound
    assert approx >= exact - 0.02 and approx <= 1.0


def test_fig8_new_landmark_inside_splits_region():
    pts = {"A": (0, 0), "B": (4, 0), "C": (2, 3.5)}
    t = Triangulation()
    t.build(pts)
    assert {frozenset(x) for x in t.triangles()} == {frozenset("ABC")}
    assert t.insert("D", (2, 1.2)) == "inside"
    assert {frozenset(x) for x in t.triangles()} == {frozenset("ABD"), frozenset("ACD"), frozenset("BCD")}
    assert t.violations() == []


def test_fig9_new_landmark_outside_adds_all_possible_regions():
    pts = {"A": (0, 0), "B": (4, 0), "C": (2, 3.5)}
    t = Triangulation()
    t.build(pts)
    # D beyond the corner C sees both edges AC and BC
    assert t.insert("D", (2, 6.0)) == "outside"
    assert {frozenset(x) for x in t.triangles()} == {frozenset("ABC"), frozenset("ACD"), frozenset("BCD")}
    assert t.violations() == []


def test_fig10_insert_then_reoptimise_adjacent_pair():
    # regions ABD and BCD (shared edge BD); E inside ABD close to BD: ABD is
    # split into ABE, ADE, BDE, then BCD/BDE are replaced by BCE/CDE (flip BD->CE)
    pts = {"A": (0.0, 0.0), "B": (3.0, -2.0), "C": (6.0, 0.0), "D": (3.0, 2.0)}
    t = Triangulation.from_triangles(pts, [("A", "B", "D"), ("B", "C", "D")])
    assert t.violations() == []
    assert t.insert("E", (2.6, 0.0)) == "inside"
    got = {frozenset(x) for x in t.triangles()}
    assert got == {frozenset("ABE"), frozenset("ADE"), frozenset("BCE"), frozenset("CDE")}
    assert t.counters["flips"] >= 1
    assert t.violations() == []


def test_fig4_prefers_less_collinear_pair():
    # four points in convex position: the diagonal giving the lower max Col wins
    pts = {"A": (0.0, 0.0), "B": (4.0, 0.0), "C": (4.6, 1.0), "D": (0.6, 1.0)}
    t = Triangulation()
    t.build(pts)
    tri = t.triangles()
    P = {k: np.array(v) for k, v in pts.items()}
    mx = max(float(collinearity(P[a], P[b], P[c])) for a, b, c in tri)
    other = {frozenset("ABC"), frozenset("ACD")} if frozenset("ABD") in {frozenset(x) for x in tri} else {frozenset("ABD"), frozenset("BCD")}
    mo = max(float(collinearity(*[P[v] for v in sorted(r)])) for r in other)
    assert mx <= mo


def test_fig7_obstacle_edge_kept_and_never_flipped():
    pts = {"A": (0.0, 0.0), "B": (4.0, 0.0), "C": (4.6, 1.0), "D": (0.6, 1.0)}
    t = Triangulation()
    t.build(pts)
    # put the obstacle on the diagonal the optimiser did not choose
    diag = ("B", "D") if t.has_edge("A", "C") else ("A", "C")
    assert t.enforce_edge(*diag)
    t.optimise()
    assert t.has_edge(*diag)
    assert t.violations() == []
    # a later insertion keeps it too
    t.insert("E", (2.3, 3.0))
    assert t.has_edge(*diag) and t.violations() == []


@SETTINGS
@given(_points(), st.randoms(use_true_random=False))
def test_five_constraints_after_every_insertion(pts, rnd):
    if len(pts) < 4:
        return
    P = {i: p for i, p in enumerate(pts)}
    order = list(P)
    rnd.shuffle(order)
    t = Triangulation()
    t.build({k: P[k] for k in order[:4]})
    for k in order[4:]:
        t.insert(k, P[k])
        sub = {j: P[j] for j in t.pos}
        assert t.violations(sub) == [], t.violations(sub)
    if t.tris:
        _independent_checks(t, P)


@SETTINGS
@given(_points(5, 16), st.randoms(use_true_random=False), st.data())
def test_constraints_with_obstacles(pts, rnd, data):
    P = {i: p for i, p in enumerate(pts)}
    t = Triangulation()
    t.build(P)
    if not t.tris:
        return
    edges = sorted(tuple(sorted(e)) for e in t.edges())
    pairs = [tuple(sorted(e)) for e in itertools.combinations(sorted(t.vertices), 2)]
    chosen = data.draw(st.lists(st.sampled_from(pairs), max_size=3, unique=True))
    kept = []
    for a, b in chosen:
        if t.enforce_edge(a, b):
            kept.append((a, b))
        else:
            t.fixed.discard(frozenset((a, b)))
    t.optimise()
    for a, b in kept:
        assert t.has_edge(a, b)
    assert t.violations() == []
    assert edges  # the map had edges to start with


@SETTINGS
@given(_points(4, 20), st.randoms(use_true_random=False))
def test_incremental_as_good_as_rebuild(pts, rnd):
    P = {i: p for i, p in enumerate(pts)}
    order = list(P)
    rnd.shuffle(order)
    inc = Triangulation()
    inc.build({k: P[k] for k in order[:4]})
    for k in order[4:]:
        inc.insert(k, P[k])
    reb = Triangulation()
    reb.build(P)
    if not reb.tris:
        return

    def max_col(t):
        return max(float(collinearity(*[np.array(t.pos[v]) for v in tr])) for tr in t.triangles())

    assert len(inc.tris) == len(reb.tris)
    # Edge flips reach a local optimum of the pairwise collinearity, so the
    # incremental set can be a hair worse than a rebuild: random search found
    # 0.44755 against 0.44736 for five points.  "As good as" within 0.01.
    assert max_col(inc) <= max_col(reb) + 0.01


def test_repair_sliver_and_reflex_hull_vertex():
    # B almost on the hull edge AC: a sliver; moving B outwards reverses it
    pts = {"A": (0.0, 0.0), "B": (2.0, -0.05), "C": (4.0, 0.0), "D": (2.0, 3.0)}
    t = Triangulation()
    t.build(pts)
    t.pos["B"] = (2.0, -0.3)
    if t.violations():
        assert t.repair() >= 0
    assert t.violations() == []
    t.pos["B"] = (2.0, 0.3)  # now inside the hull edge A-C: reflex hull vertex
    if t.violations():
        assert t.repair() >= 0
    assert t.violations() == []
