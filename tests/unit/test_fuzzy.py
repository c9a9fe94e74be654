"""Fuzzy numbers as alpha-cuts (paper 3.2.1) and eq. (3)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from services.core.fuzzy import (
    LEVELS,
    Fuzzy,
    FuzzyError,
    cartesian_to_polar,
    fcos,
    fsin,
    imprecision,
    normalize_angle,
    polar_to_cartesian,
)

val = st.floats(-50, 50, allow_nan=False)
spread = st.floats(0, 5, allow_nan=False)


@settings(max_examples=50, deadline=None)
@given(val, spread, val, spread)
def test_interval_arithmetic_per_cut(a, sa, b, sb):
    A, B = Fuzzy.around(a, sa), Fuzzy.around(b, sb)
    for alpha in LEVELS:
        (a1, a2), (b1, b2) = A.cut(alpha), B.cut(alpha)
        assert (A + B).cut(alpha) == pytest.approx((a1 + b1, a2 + b2))
        assert (A - B).cut(alpha) == pytest.approx((a1 - b2, a2 - b1))
        prods = [a1 * b1, a1 * b2, a2 * b1, a2 * b2]
        assert (A * B).cut(alpha) == pytest.approx((min(prods), max(prods)))
    if not (B.lo[0] <= 0 <= B.hi[0]):
        q = A / B
        for alpha in LEVELS:
            (a1, a2), (b1, b2) = A.cut(alpha), B.cut(alpha)
            qs = [a1 / b1, a1 / b2, a2 / b1, a2 / b2]
            assert q.cut(alpha) == pytest.approx((min(qs), max(qs)))
    else:
        with pytest.raises(FuzzyError):
            A / B


def test_division_refuses_zero_in_support():
    with pytest.raises(FuzzyError):
        Fuzzy.around(1.0, 1.0) / Fuzzy.triangular(-0.1, 0.5, 1.0)
    assert (Fuzzy.crisp(1.0) / Fuzzy.triangular(0.5, 1.0, 2.0)).support == pytest.approx((0.5, 2.0))


def test_angle_wrap_across_pi():
    h = normalize_angle(Fuzzy.around(math.pi - 0.05, 0.2))  # crosses +pi
    assert h.width(0.0) == pytest.approx(0.4)
    x, y = polar_to_cartesian(Fuzzy.around(3.0, 0.1), h)
    assert x.hi[0] < 0  # behind the robot
    assert y.lo[0] < 0 < y.hi[0]
    r, phi = cartesian_to_polar(x, y)
    assert phi.width(0.0) < 1.0  # one short interval, not a near-full circle
    assert phi.contains(math.pi - 0.05) or phi.contains(-math.pi - 0.05)
    c = fcos(Fuzzy.around(math.pi, 0.1))
    assert c.lo[0] == pytest.approx(-1.0) and c.hi[0] == pytest.approx(math.cos(math.pi - 0.1))
    s = fsin(Fuzzy.around(math.pi / 2, 0.3))
    assert s.hi[0] == pytest.approx(1.0)


def test_eq3_imprecision():
    # crisp: 0; 0.7-cut distance width w and heading width v
    assert imprecision(Fuzzy.crisp(2.0), Fuzzy.crisp(0.3)) == 0.0
    d, h = Fuzzy.around(5.0, 1.0), Fuzzy.around(0.0, 0.5)
    w, v = 2 * 0.3 * 1.0, 2 * 0.3 * 0.5
    assert imprecision(d, h) == pytest.approx(0.2 * math.tanh(w) + 0.8 * v / (2 * math.pi))
    assert imprecision(Fuzzy.around(5, 1000), Fuzzy.around(0, 100)) == pytest.approx(1.0)
    assert imprecision(d, h, lam=1.0) == pytest.approx(math.tanh(w))
    assert imprecision(d, h, lam=0.0) == pytest.approx(v / (2 * math.pi))


def test_nested_cuts_validated():
    with pytest.raises(FuzzyError):
        Fuzzy(np.array([0, 1, 2, 3, 4, 5.0]), np.array([1, 1, 1, 1, 1, 1.0]))
    with pytest.raises(FuzzyError):
        Fuzzy.triangular(1, 0, 2)
