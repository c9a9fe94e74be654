"""Physics (pymunk world, bumpers) and wheel odometry."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.odometry import Odometry, OdometryParams, compose, relative_motion
from sim.physics import MAX_V, MAX_W, PhysicsParams, World, wrap_angle
from sim.scenario import SCENARIO_DIR, load_scenario, parse_scenario, robot_footprint

QUIET = PhysicsParams(speed_noise=0.0, turn_noise=0.0, curvature_noise=0.0)


def arena(starts, landmarks=(), obstacles=(), w=8.0, h=6.5):
    lms = list(landmarks) or [{"code": 21, "x": 7.5, "y": 6.0, "scale": 2.0}]
    return parse_scenario({
        "name": "test", "arena": {"width": w, "height": h}, "target": lms[0]["code"],
        "landmarks": lms, "obstacles": list(obstacles),
        "starts": [{"x": x, "y": y, "theta": t} for x, y, t in starts],
    })


def drive(world, seconds, v, w, dt=0.1):
    bumps, pen = [], 0.0
    for _ in range(round(seconds / dt)):
        world.step(dt, v, w)
        bumps += world.bumps()
        pen = max(pen, world.penetration())
    return bumps, pen


# --- driving ------------------------------------------------------------------
def test_drives_straight():
    world = World(arena([(1.0, 3.0, 0)]), 0, seed=1, params=QUIET)
    bumps, _ = drive(world, 5.0, 0.4, 0.0)
    x, y, yaw = world.pose
    ramp_loss = 0.5 * 0.4 ** 2 / QUIET.max_accel           # accelerating takes a moment
    assert x == pytest.approx(1.0 + 0.4 * 5.0 - ramp_loss, abs=0.01)
    assert abs(y - 3.0) < 1e-3 and abs(yaw) < 1e-3
    assert world.path_length == pytest.approx(x - 1.0, abs=1e-6)
    assert world.velocity[0] == pytest.approx(0.4, abs=0.01)
    assert bumps == [] and world.collisions == 0


def test_drives_along_its_heading_and_backwards():
    world = World(arena([(3.0, 3.0, 120)]), 0, seed=1, params=QUIET)
    drive(world, 2.0, 0.3, 0.0)
    drive(world, 0.5, 0.0, 0.0)              # the ramp down gives back what the ramp up lost
    x, y, _ = world.pose
    assert math.atan2(y - 3.0, x - 3.0) == pytest.approx(math.radians(120), abs=1e-3)
    assert math.dist((x, y), (3, 3)) == pytest.approx(0.6, abs=0.01)
    drive(world, 2.0, -0.3, 0.0)
    drive(world, 0.5, 0.0, 0.0)
    assert math.dist(world.pose[:2], (3, 3)) < 0.01
    assert world.path_length == pytest.approx(1.2, abs=0.06)


def test_speed_and_turn_rate_are_clamped():
    world = World(arena([(1.0, 3.0, 0)]), 0, seed=1, params=QUIET)
    drive(world, 4.0, 10.0, 0.0)
    assert world.pose[0] - 1.0 <= MAX_V * 4.0 + 1e-6
    assert world.velocity[0] == pytest.approx(MAX_V, abs=0.01)
    world = World(arena([(4.0, 3.0, 0)]), 0, seed=1, params=QUIET)
    drive(world, 1.0, 0.0, -20.0)
    assert world.velocity[1] == pytest.approx(-MAX_W, abs=0.02)
    assert -MAX_W * 1.0 - 1e-6 <= wrap_angle(world.pose[2]) < 0


def test_turns_in_place():
    world = World(arena([(4.0, 3.0, 0)]), 0, seed=1, params=QUIET)
    drive(world, 2.0, 0.0, 1.0)
    x, y, yaw = world.pose
    ramp_loss = 0.5 * 1.0 ** 2 / QUIET.max_ang_accel
    assert yaw == pytest.approx(2.0 - ramp_loss, abs=0.01)
    drive(world, 0.5, 0.0, 0.0)
    assert world.pose[2] == pytest.approx(2.0, abs=0.01)
    assert math.dist(world.pose[:2], (4.0, 3.0)) < 0.01
    drive(world, 2.0, 0.0, -1.0)
    drive(world, 0.5, 0.0, 0.0)
    assert abs(wrap_angle(world.pose[2])) < 0.01
    assert world.velocity == pytest.approx((0.0, 0.0), abs=1e-6)
    assert world.bumps() == []


def test_drives_an_arc():
    world = World(arena([(4.0, 2.0, 0)]), 0, seed=1, params=QUIET)
    drive(world, 10.0, 0.3, 0.3)             # radius 1 m about (4, 3)
    x, y, _ = world.pose
    assert math.dist((x, y), (4.0, 3.0)) == pytest.approx(1.0, abs=0.05)


def test_actuation_noise_is_small_and_seeded():
    def run(seed):
        world = World(arena([(1.0, 3.0, 0)]), 0, seed=seed)
        drive(world, 6.0, 0.5, 0.0)
        return world.pose

    a, b, c = run(3), run(3), run(4)
    assert a == b
    assert a != c
    assert abs(a[1] - 3.0) < 0.1 and abs(a[0] - 4.0) < 0.15


# --- walls and bumpers ------------------------------------------------------------
def test_stops_at_arena_wall_without_sinking():
    world = World(arena([(6.0, 3.0, 0)]), 0, seed=1, params=QUIET)
    bumps, pen = drive(world, 6.0, MAX_V, 0.0)       # would go 3 m; the wall is 1.75 m away
    x, y, yaw = world.pose
    assert pen < 0.05
    assert 8.0 - 0.25 - 0.05 <= x <= 8.0 - 0.25 + 0.05
    assert max(cx for cx, _ in robot_footprint(x, y, yaw)) <= 8.0 + 0.05
    assert abs(y - 3.0) < 0.01 and abs(yaw) < 0.01
    assert world.collisions == 1
    assert bumps and {b.side for b in bumps} == {"front"}
    last = bumps[-1]
    assert last.x_ego == pytest.approx(0.25, abs=0.03)
    assert abs(last.y_ego) <= 0.26
    assert last.x_world == pytest.approx(8.0, abs=0.05)
    x_before = world.pose[0]
    drive(world, 1.0, MAX_V, 0.0)
    assert abs(world.pose[0] - x_before) < 0.005       # stays stopped while pushing
    assert world.collisions == 1                       # one contact, however long


def test_corner_first_into_wall_does_not_sink():
    world = World(arena([(6.5, 5.0, 40)]), 0, seed=1, params=QUIET)
    bumps, pen = drive(world, 6.0, MAX_V, 0.0)
    assert pen < 0.05
    x, y, yaw = world.pose
    fp = robot_footprint(x, y, yaw)
    assert max(cx for cx, _ in fp) <= 8.0 + 0.05 and max(cy for _, cy in fp) <= 6.5 + 0.05
    assert bumps and bumps[0].side == "front"


def test_rear_bump_against_a_landmark():
    s = arena([(3.0, 3.0, 0)], landmarks=[{"code": 9, "x": 2.0, "y": 3.0}])
    world = World(s, 0, seed=1, params=QUIET)
    assert world.distance_to_landmark(9) == pytest.approx(3.0 - 2.15)
    bumps, pen = drive(world, 4.0, -0.3, 0.0)
    assert pen < 0.05
    assert bumps and {b.side for b in bumps} == {"rear"}
    b = bumps[0]
    assert b.x_ego == pytest.approx(-0.25, abs=0.03)
    assert abs(b.y_ego) <= 0.16                          # the box face is 0.30 wide
    assert b.x_world == pytest.approx(2.15, abs=0.03)
    assert abs(b.y_world - 3.0) <= 0.16
    assert world.distance_to_landmark(9) == pytest.approx(0.25, abs=0.03)


def test_side_contact_counts_by_half():
    # the box touches the left flank near the front corner as the robot turns
    s = arena([(3.0, 3.0, 0)], obstacles=[{"type": "box", "x": 3.05, "y": 3.45, "w": 0.2, "h": 0.2}])
    world = World(s, 0, seed=1, params=QUIET)
    bumps, pen = drive(world, 1.0, 0.0, 1.0)
    assert bumps and pen < 0.05
    b = bumps[0]
    assert b.side == "front" and b.x_ego > 0 and b.y_ego > 0.2
    s = arena([(3.0, 3.0, 180)], obstacles=[{"type": "box", "x": 2.95, "y": 2.55, "w": 0.2, "h": 0.2}])
    world = World(s, 0, seed=1, params=QUIET)
    bumps, _ = drive(world, 1.0, 0.0, -1.0)
    assert bumps and bumps[0].side == "rear" and bumps[0].x_ego < 0


@pytest.mark.parametrize("obstacle", [
    {"type": "box", "x": 4.0, "y": 3.0, "w": 0.3, "h": 0.3},
    {"type": "wall", "x1": 4.0, "y1": 2.0, "x2": 4.0, "y2": 4.0},
], ids=["box", "wall"])
def test_obstacles_stop_the_robot(obstacle):
    world = World(arena([(2.0, 3.0, 0)], obstacles=[obstacle]), 0, seed=1, params=QUIET)
    bumps, pen = drive(world, 8.0, MAX_V, 0.0)
    face = 4.0 - (0.15 if obstacle["type"] == "box" else 0.05)
    assert pen < 0.05
    assert world.pose[0] == pytest.approx(face - 0.25, abs=0.05)
    assert bumps and bumps[0].side == "front"
    assert bumps[0].x_world == pytest.approx(face, abs=0.03)


def test_between_wall_blocks_and_counts_separate_collisions():
    s = load_scenario(SCENARIO_DIR / "class4_walls.yaml")
    world = World(s, 0, seed=2, params=QUIET)
    x0 = world.pose[0]
    bumps, pen = drive(world, 12.0, MAX_V, 0.0)   # slides along the wall into landmark 11
    assert pen < 0.05 and bumps
    assert world.pose[0] < 4.5                 # did not get through the 8-11-14 barrier
    assert 1 <= world.collisions <= 2
    n = world.collisions
    drive(world, 1.5, -0.3, 0.0)               # back off ...
    assert world.bumps() == []
    drive(world, 3.0, 0.3, 0.0)                # ... and hit it again
    assert world.collisions == n + 1
    assert world.path_length > world.pose[0] - x0


def test_bumps_are_reported_each_step_while_pressed_and_then_cleared():
    world = World(arena([(7.0, 3.0, 0)]), 0, seed=1, params=QUIET)
    drive(world, 3.0, MAX_V, 0.0)
    world.step(0.1, MAX_V, 0.0)
    assert len(world.bumps()) == 1
    assert world.bumps() == []                # cleared by the call
    world.step(0.1, MAX_V, 0.0)
    world.step(0.1, MAX_V, 0.0)
    assert len(world.bumps()) == 2            # one per step while pressed
    drive(world, 1.0, -0.3, 0.0)              # back off
    world.step(0.1, 0.0, 0.0)
    assert world.bumps() == []
    assert world.collisions == 1


def test_distance_to_landmark_and_bad_start():
    s = load_scenario(SCENARIO_DIR / "class1_single.yaml")
    world = World(s, 0, seed=0)
    assert world.pose == pytest.approx((1.0, 3.25, 0.0))
    assert world.distance_to_landmark(21) == pytest.approx(6.8 - 0.3 - 1.0)
    with pytest.raises(KeyError):
        world.distance_to_landmark(3)
    with pytest.raises(IndexError):
        World(s, len(s.starts), seed=0)


def test_world_is_deterministic_for_a_seed():
    s = load_scenario(SCENARIO_DIR / "class2_small_obstacles.yaml")

    def run(seed):
        world = World(s, 0, seed=seed)
        rng = np.random.default_rng(99)
        trace = []
        for _ in range(150):
            world.step(0.1, float(rng.uniform(0.1, 0.5)), float(rng.uniform(-0.4, 0.4)))
            trace.append((world.pose, tuple(world.bumps())))
        return trace, world.collisions, world.path_length

    assert run(5) == run(5)
    assert run(5)[0][-1] != run(6)[0][-1]


@pytest.mark.parametrize("name,start", [("class4_walls.yaml", 2), ("class3_landmarks.yaml", 3),
                                        ("class2_small_obstacles.yaml", 2)])
def test_random_driving_never_sinks_or_leaves_the_arena(name, start):
    s = load_scenario(SCENARIO_DIR / name)
    world = World(s, start, seed=start)
    rng = np.random.default_rng(start)
    worst_pen = worst_out = 0.0
    for k in range(600):                       # 60 s, a new command every 2 s
        if k % 20 == 0:
            v, w = rng.uniform(-0.5, 0.5), rng.uniform(-1.5, 1.5)
        world.step(0.1, v, w)
        world.bumps()
        worst_pen = max(worst_pen, world.penetration())
        fp = robot_footprint(*world.pose)
        worst_out = max(worst_out, max(max(-x, x - s.arena.width, -y, y - s.arena.height)
                                       for x, y in fp))
    assert world.collisions >= 3               # it did meet things
    assert worst_pen < 0.05 and worst_out < 0.05


# --- odometry -------------------------------------------------------------------------
def _motions(rng, n):
    """True per-step motions: straight runs, arcs, turns in place, stops."""
    out = []
    for _ in range(n):
        kind = rng.integers(4)
        dt = 0.1
        v = [rng.uniform(0.05, 0.5), rng.uniform(-0.5, 0.5), 0.0, 0.0][kind]
        w = [0.0, rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), 0.0][kind]
        if abs(w) > 1e-9:
            r = v / w
            a = w * dt
            out.append((r * math.sin(a), r * (1 - math.cos(a)), a))
        else:
            out.append((v * dt, 0.0, 0.0))
    return out


def _coverage(odo, motions):
    inside = 0
    for m in motions:
        dx, dy, dyaw, sx, sy, syaw = odo.measure(*m)
        inside += (abs(dx - m[0]) <= sx and abs(dy - m[1]) <= sy and abs(dyaw - m[2]) <= syaw)
    return inside / len(motions)


def test_odometry_error_is_inside_its_spread_99_percent_of_steps():
    motions = _motions(np.random.default_rng(0), 20000)
    assert _coverage(Odometry(np.random.default_rng(1)), motions) >= 0.99
    # the check can fail: spreads of one standard deviation would not do
    tight = Odometry(np.random.default_rng(1), OdometryParams(k_sigma=1.0))
    assert _coverage(tight, motions) < 0.9


def test_odometry_spread_bounds_the_world_motion():
    s = load_scenario(SCENARIO_DIR / "class2_small_obstacles.yaml")
    world = World(s, 1, seed=3)
    odo = Odometry(np.random.default_rng(4))
    rng = np.random.default_rng(5)
    inside = n = 0
    errors = []
    for _ in range(1500):
        world.step(0.1, float(rng.uniform(-0.1, 0.5)), float(rng.uniform(-1.5, 1.5)))
        world.bumps()
        true = world.take_true_motion()
        dx, dy, dyaw, sx, sy, syaw = odo.measure(*true)
        errors.append(abs(dyaw - true[2]) / max(syaw, 1e-12))
        inside += (abs(dx - true[0]) <= sx and abs(dy - true[1]) <= sy and abs(dyaw - true[2]) <= syaw)
        n += 1
    assert inside / n >= 0.99
    assert np.median(errors) > 0.05          # the errors are real, not hidden in huge spreads


def test_odometry_spreads_grow_with_turning():
    odo = Odometry(np.random.default_rng(0))
    straight = odo.measure(0.05, 0.0, 0.0)
    arc = odo.measure(0.05, 0.0, 0.1)
    sharp = odo.measure(0.05, 0.0, 0.3)
    for i in (3, 4, 5):
        assert straight[i] < arc[i] < sharp[i]
    spin = odo.measure(0.0, 0.0, 0.15)
    still = odo.measure(0.0, 0.0, 0.0)
    assert spin[5] > 10 * still[5] and spin[3] > still[3]
    # the yaw error is a larger fraction of a turn than the distance error of a run
    assert sharp[5] / 0.3 > straight[3] / 0.05


def test_odometry_errors_grow_with_turning_and_are_unbiased():
    odo = Odometry(np.random.default_rng(2))
    def errs(m, n=4000):
        e = np.array([np.subtract(odo.measure(*m)[:3], m) for _ in range(n)])
        return e.mean(axis=0), e.std(axis=0)
    mean_s, sd_s = errs((0.05, 0.0, 0.0))
    mean_t, sd_t = errs((0.05, 0.0, 0.3))
    assert np.all(sd_t > sd_s)
    assert np.all(np.abs(mean_t) < 4 * sd_t / math.sqrt(4000))


def test_odometry_is_deterministic_from_the_rng():
    motions = _motions(np.random.default_rng(7), 50)
    a = [Odometry(np.random.default_rng(3)).measure(*m) for m in motions]
    b = [Odometry(np.random.default_rng(3)).measure(*m) for m in motions]
    c = [Odometry(np.random.default_rng(4)).measure(*m) for m in motions]
    assert a == b and a != c
    assert Odometry(11).measure(0.1, 0, 0.1) == Odometry(11).measure(0.1, 0, 0.1)


def test_compose_and_relative_motion_are_inverse():
    p0 = (1.0, 2.0, 2.5)
    m = (0.3, -0.1, 0.4)
    p1 = compose(p0, m)
    assert relative_motion(p0, p1) == pytest.approx(m)
    world = World(arena([(3.0, 3.0, 30)]), 0, seed=0)
    start = world.pose
    world.step(1.0, 0.3, 0.5)
    true = world.take_true_motion()
    assert compose(start, true) == pytest.approx(world.pose, abs=1e-9)
    assert world.take_true_motion() == (0.0, 0.0, 0.0)
