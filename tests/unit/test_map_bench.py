"""The bench's figures: structure, and the tightness goals on a small sample."""
from __future__ import annotations

import json

from services.lab.bench_map import SIZES, speed, tightness


def test_tightness_goals_small_sample():
    r = tightness(trials=25, samples=4000, seed=3)
    assert r["estimates"] >= 40
    assert r["containment"] >= 0.99  # the truth inside the support
    assert r["outer_bound_rate"] >= 0.99  # every sampled exact value inside
    assert r["width_ratio_median"] <= 1.5
    # far tighter than Cramer's rule in plain interval arithmetic
    assert r["naive_refused_rate"] > r["refused_rate"]
    assert r["naive_xy_support_diagonal_median_m"] > 5 * r["distance_support_median_m"]


def test_speed_figures_structure():
    s = speed(10, updates=2)
    assert set(s) >= {"update_ms", "propagate_ms", "build_ms", "beta_units", "regions"}
    assert s["update_ms"] > 0 and s["propagate_ms"] > 0
    assert s["propagate_located"] == 10  # everything located from one region's three landmarks
    assert s["beta_units"] > 0 and s["regions"] > 0
    json.dumps(s)
    assert SIZES == (10, 30, 100, 1000)
