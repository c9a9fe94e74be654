"""Fuzzy beta-coefficient network (paper 3.1, 3.2.2): eqs. (1)-(3)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.core.fuzzy import Fuzzy, FuzzyError, imprecision
from services.lab.bench_map import _sample_box, egocentric, naive_estimate, noisy_sighting, rhombus
from services.map_manager.beta import (
    LEVEL_07,
    BetaNetwork,
    barycentric,
    beta_sets,
    estimate,
    imprecision_loc,
    loc_from_fuzzy,
)

SETTINGS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _polar(P):
    return np.hypot(P[:, 0], P[:, 1]), np.arctan2(P[:, 1], P[:, 0])


def _crisp_loc(r, p):
    return loc_from_fuzzy(Fuzzy.crisp(r), Fuzzy.crisp(p))


def _prescott(P, Q):
    """Prescott's exact beta-coefficients: beta = X^-1 X_D, X'_D = X' beta."""
    X = np.vstack([P[:3].T, np.ones(3)])
    beta = np.linalg.solve(X, np.array([P[3, 0], P[3, 1], 1.0]))
    Xp = np.vstack([Q[:3].T, np.ones(3)])
    return beta, (Xp @ beta)[:2]


def _pose(rng_vals):
    x, y, h = rng_vals
    c, s = math.cos(-h), math.sin(-h)
    return lambda W: (W - np.array([x, y])) @ np.array([[c, -s], [s, c]]).T


coord = st.floats(-6, 6, allow_nan=False)
pose = st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-math.pi, math.pi))


@SETTINGS
@given(st.lists(st.tuples(coord, coord), min_size=4, max_size=4), pose, pose)
def test_zero_imprecision_equals_prescott(pts, pose1, pose2):
    W = np.array(pts)
    A, B, C = W[0], W[1], W[2]
    area = abs((B[0] - A[0]) * (C[1] - A[1]) - (B[1] - A[1]) * (C[0] - A[0]))
    P, Q = _pose(pose1)(W), _pose(pose2)(W)
    if area < 0.5 or np.min(np.hypot(P[:, 0], P[:, 1])) < 0.2 or np.min(np.hypot(Q[:, 0], Q[:, 1])) < 0.2:
        return
    beta, d_exact = _prescott(P, Q)
    r1, p1 = _polar(P)
    r2, p2 = _polar(Q)
    loc4 = np.stack([_crisp_loc(r1[i], p1[i]) for i in range(4)])
    bs = beta_sets(loc4[None])
    assert bs.ok[0]
    np.testing.assert_allclose(bs.mid[0], beta, atol=1e-9)
    np.testing.assert_allclose(bs.poly[0, 0].mean(axis=0), beta[:2], atol=1e-9)
    assert bs.poly.shape[0] == 1  # a crisp configuration is never subdivided
    loc3 = np.stack([_crisp_loc(r2[i], p2[i]) for i in range(3)])
    out = estimate(bs, loc3[None])[0]
    rd, pd = math.hypot(*d_exact), math.atan2(d_exact[1], d_exact[0])
    np.testing.assert_allclose(out[0], rd, atol=1e-7)
    np.testing.assert_allclose(out[1], rd, atol=1e-7)
    if rd > 1e-3:
        assert abs(((out[2, 0] - pd + math.pi) % (2 * math.pi)) - math.pi) < 1e-6
        assert out[3, 0] - out[2, 0] < 1e-6


def test_network_zero_imprecision_chain_like_fig2():
    # Fig. 2: ABC/D, BCD/E, BDE/F; seeing A, B, C locates D, E and F exactly
    W = {"A": (0.0, 0.0), "B": (2.0, 0.0), "C": (1.0, 1.8), "D": (3.0, 1.9), "E": (2.2, 3.6), "F": (4.2, 3.4)}
    see1 = _pose((1.0, -4.0, 1.2))
    see2 = _pose((-2.0, 6.0, -0.7))
    def sight(f, codes):
        P = f(np.array([W[c] for c in codes]))
        r, p = _polar(P)
        return {c: (Fuzzy.crisp(r[i]), Fuzzy.crisp(p[i])) for i, c in enumerate(codes)}
    net = BetaNetwork()
    net.activate(sight(see1, list(W)))
    res = net.create_units([(("A", "B", "C"), "D"), (("B", "C", "D"), "E"), (("B", "D", "E"), "F")])
    assert all(ok for ok, _ in res)
    net.activate(sight(see2, ["A", "B", "C"]))
    rounds = net.propagate()
    assert rounds >= 3
    truth = see2(np.array([W[c] for c in "DEF"]))
    for c, (x, y) in zip("DEF", truth):
        loc = net.location(c)
        assert loc is not None
        assert loc[0, 0] == pytest.approx(math.hypot(x, y), abs=1e-6)
        assert loc[2, 0] == pytest.approx(math.atan2(y, x), abs=1e-6)


@SETTINGS
@given(st.integers(0, 10_000))
def test_containment_under_bounded_noise(seed):
    """The truth is inside the support, and so is every sampled exact value."""
    rng = np.random.default_rng(seed)
    P = rhombus(rng)
    r1, p1 = egocentric(P, rng)
    r2, p2 = egocentric(P, rng)
    f1 = [noisy_sighting(r1[i], p1[i], rng.uniform(0.05, 0.15), math.radians(rng.uniform(2, 5)), rng) for i in range(4)]
    f2 = [noisy_sighting(r2[i], p2[i], rng.uniform(0.05, 0.15), math.radians(rng.uniform(2, 5)), rng) for i in range(3)]
    loc4 = np.stack([loc_from_fuzzy(*f) for f in f1])
    loc3 = np.stack([loc_from_fuzzy(*f) for f in f2])
    bs = beta_sets(loc4[None])
    if not bs.ok[0]:
        return
    out = estimate(bs, loc3[None])[0]
    assert out[0, 0] - 1e-9 <= r2[3] <= out[1, 0] + 1e-9
    assert (p2[3] - out[2, 0]) % (2 * math.pi) <= out[3, 0] - out[2, 0] + 1e-9
    for lv in (0, LEVEL_07):
        S4, S3 = _sample_box(loc4, 3000, rng, lv), _sample_box(loc3, 3000, rng, lv)
        b, _ = barycentric(S4[:, 0], S4[:, 1], S4[:, 2], S4[:, 3])
        D = np.einsum("ni,nij->nj", b, S3)
        r = np.hypot(D[:, 0], D[:, 1])
        assert r.min() >= out[0, lv] - 1e-9 and r.max() <= out[1, lv] + 1e-9
        cen = 0.5 * (out[2, -1] + out[3, -1])
        a = cen + (np.arctan2(D[:, 1], D[:, 0]) - cen + math.pi) % (2 * math.pi) - math.pi
        assert a.min() >= out[2, lv] - 1e-9 and a.max() <= out[3, lv] + 1e-9
    # and the support is far tighter than naive interval arithmetic
    nv = naive_estimate(f1, f2 + [f2[0]])
    if nv is not None:
        assert out[1, 0] - out[0, 0] < math.hypot(nv[0].width(0), nv[1].width(0))


def test_alpha_cuts_nested_and_tighter_above():
    rng = np.random.default_rng(5)
    P = rhombus(rng)
    r1, p1 = egocentric(P, rng)
    loc4 = np.stack([loc_from_fuzzy(Fuzzy.around(r1[i], 0.1 * r1[i]), Fuzzy.around(p1[i], 0.05)) for i in range(4)])
    bs = beta_sets(loc4[None])
    out = estimate(bs, loc4[None, :3])[0]
    assert np.all(np.diff(out[0]) >= -1e-12) and np.all(np.diff(out[1]) <= 1e-12)
    assert out[1, -1] - out[0, -1] < 1e-9 < out[1, 0] - out[0, 0]
    Fuzzy(out[0], out[1])  # validates nesting


def test_division_refused_when_determinant_support_holds_zero():
    # A, B, C nearly collinear with enough imprecision: det X can be 0
    P = np.array([[3.0, -1.0], [3.0, 0.0], [3.05, 1.0], [5.0, 0.5]])
    r, p = _polar(P)
    locs = np.stack([loc_from_fuzzy(Fuzzy.around(r[i], 0.1 * r[i]), Fuzzy.around(p[i], 0.03)) for i in range(4)])
    bs = beta_sets(locs[None])
    assert not bs.ok[0]
    assert "holds 0" in bs.reasons[0]
    assert bs.det_lo[0] <= 0.0 <= bs.det_hi[0]
    net = BetaNetwork()
    for i, c in enumerate("ABCD"):
        net.object_unit(c)
    res = net.create_units([(("A", "B", "C"), "D")], locs[None])
    assert res == [(False, bs.reasons[0])]
    assert net.n_units == 0 and net.counters["beta_refused"] == 1 and len(net.refused) == 1
    # the fuzzy division of 3.2.1 refuses the same determinant
    with pytest.raises(FuzzyError):
        Fuzzy.around(0.1, 0.5).reciprocal()


def test_determinant_margin_is_outer():
    """det X range holds the exact determinant of sampled configurations."""
    rng = np.random.default_rng(11)
    for _ in range(30):
        P = rhombus(rng)
        r, p = egocentric(P, rng)
        locs = np.stack([loc_from_fuzzy(Fuzzy.around(r[i], 0.15 * r[i]), Fuzzy.around(p[i], 0.09)) for i in range(4)])
        bs = beta_sets(locs[None])
        S = _sample_box(locs, 4000, rng)
        _, det = barycentric(S[:, 0], S[:, 1], S[:, 2], S[:, 3])
        assert bs.det_lo[0] <= det.min() + 1e-12 and det.max() <= bs.det_hi[0] + 1e-12


def test_angle_wrap_behind_the_robot():
    # the rhombus straight behind the robot: headings cross +-pi
    # (precise enough that the estimate's support cannot hold the robot itself)
    P = rhombus(np.random.default_rng(0)) + np.array([-4.0, 0.0])
    Q = rhombus(np.random.default_rng(0)) + np.array([-3.5, 0.2])
    r1, p1 = _polar(P)
    r2, p2 = _polar(Q)
    assert np.any(p1 > 0) and np.any(p1 < 0)
    loc4 = np.stack([loc_from_fuzzy(Fuzzy.around(r1[i], 0.01 * r1[i]), Fuzzy.around(p1[i], 0.01)) for i in range(4)])
    loc3 = np.stack([loc_from_fuzzy(Fuzzy.around(r2[i], 0.01 * r2[i]), Fuzzy.around(p2[i], 0.01)) for i in range(3)])
    bs = beta_sets(loc4[None])
    assert bs.ok[0]
    out = estimate(bs, loc3[None])[0]
    assert out[0, 0] > 0.5
    assert out[3, 0] - out[2, 0] < 1.0  # one short interval, not a near-full circle
    assert (p2[3] - out[2, 0]) % (2 * math.pi) <= out[3, 0] - out[2, 0]
    assert -math.pi < 0.5 * (out[2, -1] + out[3, -1]) <= math.pi


def test_eq3_values():
    d = Fuzzy.trapezoidal(1.0, 1.5, 2.5, 3.0)
    h = Fuzzy.triangular(-0.5, 0.0, 0.5)
    i_d = d.width(0.7)
    i_h = h.width(0.7)
    expect = 0.2 * math.tanh(i_d) + 0.8 * i_h / (2 * math.pi)
    assert imprecision(d, h) == pytest.approx(expect)
    assert imprecision_loc(loc_from_fuzzy(d, h)) == pytest.approx(expect)
    # crisp location: 0; heading the full circle and huge distance: about 1
    assert imprecision_loc(loc_from_fuzzy(Fuzzy.crisp(3.0), Fuzzy.crisp(1.0))) == pytest.approx(0.0)
    full = loc_from_fuzzy(Fuzzy.around(50.0, 49.0), Fuzzy.around(0.0, 10 * math.pi))  # 0.7-cut wider than 2 pi
    assert imprecision_loc(full) == pytest.approx(1.0, abs=1e-6)
    assert imprecision_loc(loc_from_fuzzy(d, h), lam=0.5, beta=2.0) == pytest.approx(
        0.5 * math.tanh(2 * i_d) + 0.5 * i_h / (2 * math.pi))


def test_object_unit_keeps_least_imprecise_estimate():
    # two beta-units compute D: from precise and from imprecise inputs
    W = {"A": (0.0, 0.0), "B": (2.0, 0.0), "C": (1.0, 1.7), "E": (-1.0, 1.8), "D": (2.0, 1.9)}
    see = _pose((1.0, -4.0, 1.0))
    P = see(np.array([W[c] for c in W]))
    r, p = _polar(P)
    crisp = {c: (Fuzzy.crisp(r[i]), Fuzzy.crisp(p[i])) for i, c in enumerate(W)}
    net = BetaNetwork()
    net.activate(crisp)
    net.create_units([(("A", "B", "C"), "D"), (("E", "B", "C"), "D")])
    # A very imprecise, E precise
    sig = dict(crisp)
    ia = list(W).index("A")
    sig["A"] = (Fuzzy.around(r[ia], 0.3 * r[ia]), Fuzzy.around(p[ia], 0.2))
    ie = list(W).index("E")
    sig["E"] = (Fuzzy.around(r[ie], 0.02 * r[ie]), Fuzzy.around(p[ie], 0.01))
    sig.pop("D")
    net.activate(sig)
    net.propagate()
    est = net.evaluate(np.arange(net.n_units))
    imps = imprecision_loc(est)
    d = net.index["D"]
    assert net.imp[d] == pytest.approx(imps.min(), rel=1e-6)
    assert net.source[d] == int(np.argmin(imps))
    assert imps.max() > imps.min() * 1.5


def test_beta_vector_per_component():
    rng = np.random.default_rng(2)
    P = rhombus(rng)
    r, p = egocentric(P, rng)
    net = BetaNetwork()
    sig = {c: (Fuzzy.around(r[i], 0.05 * r[i]), Fuzzy.around(p[i], 0.03)) for i, c in enumerate("ABCD")}
    net.activate(sig)
    net.create_units([(("A", "B", "C"), "D")])
    ba, bb, bc = net.beta_vector(("A", "B", "C"), "D")
    # the rhombus: D = A + C - B, beta = (1, -1, 1)
    for f, v in zip((ba, bb, bc), (1.0, -1.0, 1.0)):
        assert f.contains(v)
        assert f.width(0.0) < 1.5


def test_near_singular_configuration_is_subdivided_and_tighter():
    """Interval subdivision: the union of the pieces' polygons is an outer
    bound too, and no wider than the single polygon."""
    rng = np.random.default_rng(19)
    P = np.array([[4.0, -1.0], [4.6, 0.1], [4.4, 1.2], [6.0, 0.6]])  # ABC close to collinear
    r, p = _polar(P)
    loc4 = np.stack([loc_from_fuzzy(Fuzzy.around(r[i], 0.04 * r[i]), Fuzzy.around(p[i], 0.02)) for i in range(4)])
    whole = beta_sets(loc4[None], split_below=0.0)
    split = beta_sets(loc4[None], split_below=0.9)
    assert whole.ok[0] and split.ok[0]
    assert whole.poly.shape[0] == 1 and split.poly.shape[0] > 1
    Q = P + np.array([-1.0, 0.5])
    r2, p2 = _polar(Q)
    loc3 = np.stack([loc_from_fuzzy(Fuzzy.around(r2[i], 0.04 * r2[i]), Fuzzy.around(p2[i], 0.02)) for i in range(3)])
    a, b = estimate(whole, loc3[None])[0], estimate(split, loc3[None])[0]
    assert b[1, 0] - b[0, 0] <= a[1, 0] - a[0, 0] + 1e-9
    assert b[3, 0] - b[2, 0] <= a[3, 0] - a[2, 0] + 1e-9
    S4, S3 = _sample_box(loc4, 5000, rng), _sample_box(loc3, 5000, rng)
    bb, _ = barycentric(S4[:, 0], S4[:, 1], S4[:, 2], S4[:, 3])
    D = np.einsum("ni,nij->nj", bb, S3)
    rr = np.hypot(D[:, 0], D[:, 1])
    assert rr.min() >= b[0, 0] - 1e-9 and rr.max() <= b[1, 0] + 1e-9
