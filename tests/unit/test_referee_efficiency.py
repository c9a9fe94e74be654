"""The referee's efficiency figures: optimal_path_m, path_ratio, target_bumps.

The referee is driven directly on a real World (no services, no bus): fast.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from sim.freespace import optimal_path_m
from sim.physics import World
from sim.referee import SUCCESS_DISTANCE_M, Referee, trajectory_sha256
from sim.scenario import parse_scenario


def _scn(obstacles=(), starts=((1.0, 2.5, 0.0),), scale=2.0):
    return parse_scenario({
        "name": "ref", "class": 2, "arena": {"width": 8.0, "height": 5.0}, "target": 21,
        "landmarks": [{"code": 21, "x": 6.0, "y": 2.5, "scale": scale}],
        "obstacles": list(obstacles),
        "starts": [{"x": x, "y": y, "theta": th} for x, y, th in starts],
    })


def _drive(scn, start=0, with_referee=True, v=0.4, w=0.0, steps=300, seed=3):
    world = World(scn, start, seed=seed)
    driver = SimpleNamespace(world=world, trajectory=[world.pose])
    ref = Referee(driver, scn, start=start, seed=seed, max_time=60) if with_referee else None
    for _ in range(steps):
        world.step(0.05, v, w)
        driver.trajectory.append(world.pose)
    return world, driver, ref


def test_success_distance_is_unchanged():
    assert SUCCESS_DISTANCE_M == 0.6


def test_record_has_the_efficiency_fields():
    scn = _scn()
    world, driver, ref = _drive(scn, steps=100)
    rec = ref.record("inproc", 0.0)
    opt = optimal_path_m(scn, 0)
    assert rec["optimal_path_m"] == round(opt, 3)
    assert opt == pytest.approx(6.0 - 0.3 - 0.6 - 1.0, abs=1e-9)        # straight to the face's region
    assert rec["path_ratio"] == round(float(world.path_length) / opt, 3)
    assert rec["path_ratio"] == pytest.approx(rec["path_length_m"] / rec["optimal_path_m"], abs=2e-3)
    assert rec["target_bumps"] == 0 and rec["collisions"] == 0
    for k in ("optimal_path_m", "path_ratio", "target_bumps"):
        assert k in rec


def test_target_bumps_are_counted_apart_and_collisions_unchanged():
    scn = _scn(obstacles=[{"type": "box", "x": 3.0, "y": 1.0, "w": 0.4, "h": 0.4}],
               starts=((1.0, 2.5, 0.0), (1.0, 1.0, 0.0)))
    # start 0 drives into the target's box, start 1 into the small box
    for start, target_hits in ((0, True), (1, False)):
        a_world, a_drv, ref = _drive(scn, start)
        b_world, b_drv, _ = _drive(scn, start, with_referee=False)
        # the referee only observes: the same trajectory, the same collision count
        assert trajectory_sha256(a_drv.trajectory) == trajectory_sha256(b_drv.trajectory)
        assert a_world.collisions == b_world.collisions >= 1
        rec = ref.record("inproc", 0.0)
        assert rec["collisions"] == a_world.collisions
        if target_hits:
            assert rec["target_bumps"] == rec["collisions"] >= 1
            assert a_world.distance_to_landmark(21) < 0.3           # the robot's front against the box
        else:
            assert rec["target_bumps"] == 0


def test_repeated_bumps_into_the_target_count_like_collisions():
    scn = _scn()
    world = World(scn, 0, seed=1)
    driver = SimpleNamespace(world=world, trajectory=[world.pose])
    ref = Referee(driver, scn, start=0, seed=1, max_time=60)
    for _ in range(250):                     # into the box and pushing on
        world.step(0.05, 0.5, 0.0)
    for _ in range(2):                       # back off, and into it again
        for _ in range(30):
            world.step(0.05, -0.5, 0.0)
        for _ in range(60):
            world.step(0.05, 0.5, 0.0)
    assert world.collisions == 3
    assert ref.target_bumps == 3


def test_no_path_gives_no_ratio():
    wall = {"type": "wall", "x1": 4.0, "y1": 0.0, "x2": 4.0, "y2": 5.0}
    scn = _scn(obstacles=[wall])
    _, _, ref = _drive(scn, steps=10)
    rec = ref.record("inproc", 0.0)
    assert rec["optimal_path_m"] is None and rec["path_ratio"] is None


def test_start_at_the_target_gives_no_ratio():
    scn = _scn(starts=((5.0, 2.5, 0.0),), scale=1.0)     # 0.85 m from the box: outside
    assert optimal_path_m(scn, 0) > 0
    scn = _scn(starts=((1.0, 2.5, 0.0), (5.3, 2.5, 0.0)), scale=1.0)
    _, _, ref = _drive(scn, start=1, steps=5, v=0.0)
    rec = ref.record("inproc", 0.0)
    assert rec["optimal_path_m"] == 0.0 and rec["path_ratio"] is None


def test_optimal_path_is_cached_per_scenario():
    from sim.freespace import free_space

    scn = _scn(obstacles=[{"type": "box", "x": 3.0, "y": 2.5, "w": 0.4, "h": 0.4}])
    for _ in range(3):
        world = World(scn, 0, seed=0)
        Referee(SimpleNamespace(world=world, trajectory=[]), scn, start=0, seed=0, max_time=1)
    fs = free_space(scn)
    assert free_space(scn) is fs and len(fs._cache) == 1   # one free space, one search per start
    assert math.isfinite(optimal_path_m(scn, 0))
