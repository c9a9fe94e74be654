"""MapCore facade: one viewframe at a time, questions, JSON snapshot."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from services.core.fuzzy import Fuzzy
from services.lab.bench_map import grid_world, sightings_of
from services.map_manager.mapcore import MapCore


def _true_polar(world, robot, heading, i):
    dx, dy = world[i] - robot
    c, s = math.cos(-heading), math.sin(-heading)
    x, y = c * dx - s * dy, s * dx + c * dy
    return math.hypot(x, y), math.atan2(y, x)


def _contains(loc, r, p):
    d, h = loc
    return d.lo[0] - 1e-9 <= r <= d.hi[0] + 1e-9 and (p - h.lo[0]) % (2 * math.pi) <= h.hi[0] - h.lo[0] + 1e-9


def test_api_round_trip():
    rng = np.random.default_rng(0)
    world = grid_world(9, rng)
    m = MapCore()
    robot, hd = np.array([0.1, 0.2]), 0.3
    m.update(sightings_of(world, robot, hd, range(9), rng))
    locs = m.locations()
    assert set(locs) == set(range(1, 10))
    for c, loc in locs.items():
        assert isinstance(loc[0], Fuzzy) and isinstance(loc[1], Fuzzy)
        assert _contains(loc, *_true_polar(world, robot, hd, c - 1))
    assert m.locate(1) is not None and m.locate(99) is None
    snap = m.snapshot()
    json.dumps(snap)  # JSON-able
    assert len(snap["regions"]) >= 8 and snap["beta_units"] and snap["arcs"]
    assert all(a["cost"] == 1.0 for a in snap["arcs"])
    st_ = m.stats()
    assert st_["regions"] == len(snap["regions"]) and st_["beta_units"] == len(snap["beta_units"])
    assert 0.0 < m.quality(list(range(1, 10))) <= 1.0
    assert m.quality([1, 2]) == 0.0 and m.quality([1, 2, 12345]) == 0.0
    # block an edge of the map: infinite arc, shown as "inf"
    a, b = snap["arcs"][0]["edge"]
    m.block_edge(a, b)
    snap = m.snapshot()
    assert [x["cost"] for x in snap["arcs"] if set(x["edge"]) == {a, b}] == ["inf"]
    assert sorted([a, b]) in snap["blocked"]
    json.dumps(snap)
    dt = m.diverting_target(9)
    assert dt["kind"] in ("edge", "direction", "landmark", "none")


def test_unknown_parameter_rejected():
    with pytest.raises(ValueError):
        MapCore({"no_such_param": 1})


def test_computes_hidden_landmarks_from_three_seen():
    rng = np.random.default_rng(1)
    world = grid_world(12, rng)
    m = MapCore()
    robot, hd = np.array([0.0, 0.0]), 0.0
    for _ in range(3):
        robot = robot + rng.uniform(-0.2, 0.2, 2)
        m.update(sightings_of(world, robot, hd, range(12), rng, sd=0.05, sh=math.radians(2)))
    reg = m.tri.triangles()[0]
    robot = robot + np.array([0.3, -0.2])
    hd = 0.4
    m.update(sightings_of(world, robot, hd, [c - 1 for c in reg], rng, sd=0.05, sh=math.radians(2)))
    locs = m.locations()
    assert len(locs) > 3  # landmarks out of sight are computed through the beta-units
    for c, loc in locs.items():
        assert _contains(loc, *_true_polar(world, robot, hd, c - 1)), c
    assert m.stats()["net_improved"] > 0


def test_diverting_target_towards_hidden_target():
    rng = np.random.default_rng(4)
    world = grid_world(16, rng)
    m = MapCore()
    robot = world[:4].mean(axis=0) * 0 + np.array([-2.5, -2.5])
    m.update(sightings_of(world, robot, 0.0, range(16), rng, noise=0.0))
    far = int(np.argmax(np.hypot(*(world - robot).T))) + 1
    dt = m.diverting_target(far)
    assert dt["kind"] in ("edge", "direction")
    if dt["kind"] == "edge":
        assert dt["left"] in m.pos and dt["right"] in m.pos


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.integers(0, 10_000), st.integers(6, 14))
def test_random_walk_keeps_constraints_and_containment(seed, n):
    rng = np.random.default_rng(seed)
    world = grid_world(n, rng)
    m = MapCore()
    robot, hd = rng.uniform(-1, 1, 2), rng.uniform(-math.pi, math.pi)
    n_units = 0
    for step in range(6):
        robot = robot + rng.uniform(-0.4, 0.4, 2)
        hd += rng.uniform(-0.3, 0.3)
        near = np.argsort(np.hypot(*(world - robot).T))
        seen = near[: rng.integers(3, n + 1)] if step >= 2 else np.arange(n)
        m.update(sightings_of(world, robot, hd, seen, rng, noise=1.0))  # truth anywhere in the support
        for c, loc in m.locations().items():
            assert _contains(loc, *_true_polar(world, robot, hd, c - 1))
        if m.tri.tris and all(v in m.pos for v in m.tri.vertices):
            v = m.tri.violations(m.pos, hysteresis=m.p["col_hysteresis"], tolerance=m.p["flip_tolerance"])
            assert v == [], v
        assert m.net.n_units >= n_units  # beta-units are never removed
        n_units = m.net.n_units
        dt = m.diverting_target(int(rng.integers(1, n + 1)))
        assert dt["kind"] in ("edge", "direction", "landmark", "none")
    json.dumps(m.snapshot())
