"""Walls found by bumping alone (services/core/walls.py), and their use by
the Pilot's way round and the Map Manager's metric route."""
from __future__ import annotations

import math

import pytest

from schemas.messages import Decision, Move, ObstaclePoint, Obstacles
from services.core.fuzzy import Fuzzy
from services.core.walls import bump_walls
from services.map_manager.mapcore import MapCore
from services.pilot import Pilot
from services.runtime.testing import Harness

pytestmark = pytest.mark.unit


def _on_line(seg, x, y, tol=1e-6) -> bool:
    x1, y1, x2, y2 = seg
    return abs((x2 - x1) * (y - y1) - (y2 - y1) * (x - x1)) / math.hypot(x2 - x1, y2 - y1) <= tol


def _ys(seg):
    return sorted((seg[1], seg[3]))


def test_a_row_of_bumps_is_a_wall_lengthened_at_both_ends():
    row = [(1.0, y) for y in (-0.3, -0.1, 0.1, 0.3)]
    (w,) = bump_walls(row, {}, extend=2.0)
    assert _on_line(w, 1.0, 0.0) and w[0] == pytest.approx(1.0) and w[2] == pytest.approx(1.0)
    assert _ys(w) == pytest.approx([-2.3, 2.3])
    # a slightly noisy row: its least-squares line, still within the tolerance of every bump
    noisy = [(1.0 + d, y) for d, y in zip((0.03, -0.04, 0.02, -0.01, 0.0), (-0.4, -0.2, 0.0, 0.2, 0.4))]
    (w,) = bump_walls(noisy, {}, extend=0.0)
    assert all(abs(x - 1.0) < 0.05 for x in (w[0], w[2])) and _ys(w) == pytest.approx([-0.4, 0.4], abs=0.05)


def test_too_few_too_short_or_scattered_bumps_are_no_wall():
    assert bump_walls([(1.0, 0.0), (1.0, 0.5)], {}) == []                     # two bumps
    assert bump_walls([(1.0, y) for y in (0.0, 0.1, 0.2, 0.3)], {}, min_span=0.5) == []   # 0.3 m: a box's face
    assert bump_walls([(1.0, 0.0), (0.0, 1.0), (-1.0, 0.2), (0.4, -1.3)], {}) == []       # no row
    assert bump_walls([(1.0, y) for y in (0.0, 0.2, 1.6, 1.8)], {}, max_gap=1.0) == []    # gaps: two short rows


def test_bumps_on_a_landmarks_box_or_a_known_wall_are_no_new_wall():
    face = [(1.0, y) for y in (-0.25, -0.1, 0.05, 0.2, 0.3)]          # the face of a scale-2 box centred at (1.3, 0)
    assert bump_walls(face, {7: (1.3, 0.0, 0.3)}) == []
    assert len(bump_walls(face, {})) == 1
    known = [(1.0, -3.0, 1.0, 3.0)]
    assert bump_walls(face, {}, walls=known) == []


def test_with_near_only_a_row_beside_a_landmark_but_the_target_is_a_wall():
    row = [(1.0, y) for y in (-0.3, -0.1, 0.1, 0.3)]
    beside = {4: (1.6, 0.9, 0.15)}       # 0.6 m past the row's end, 0.6 m off its line: within 0.21 + 1.0
    far = {4: (3.5, 0.0, 0.15)}          # 2.5 m off the row
    assert len(bump_walls(row, beside, anchors=beside, near=1.0)) == 1
    assert bump_walls(row, far, anchors=far, near=1.0) == []
    assert bump_walls(row, beside, anchors={}, near=1.0) == []      # the landmark is the target: no anchor
    assert len(bump_walls(row, far, anchors=far)) == 1              # near None: anywhere, as before
    # the far row used up, a second row beside the landmark is still found
    other = [(x, 1.0) for x in (2.3, 2.6, 2.9, 3.2)]
    (w,) = bump_walls(row + other, far, anchors=far, near=1.0)
    assert _on_line(w, 2.6, 1.0)


def test_a_wall_stops_at_a_located_landmark_on_its_line_and_two_rows_are_two_walls():
    row = [(1.0, y) for y in (-0.3, -0.1, 0.1, 0.3)]
    (w,) = bump_walls(row, {4: (1.0, 1.2, 0.15)}, extend=2.0)      # a landmark 0.9 m beyond the row's end
    assert _ys(w) == pytest.approx([-2.3, 1.2])
    (w,) = bump_walls(row, {4: (2.0, 1.2, 0.15)}, extend=2.0)      # one off the line does not stop it
    assert _ys(w) == pytest.approx([-2.3, 2.3])
    other = [(x, -1.0) for x in (-0.4, -0.1, 0.2, 0.5)]
    walls = bump_walls(row + other, {}, extend=0.0)
    assert len(walls) == 2 and any(_on_line(s, 1.0, 0.0) for s in walls) and any(_on_line(s, 0.0, -1.0) for s in walls)


def _pt(x, y):
    return ObstaclePoint(x=Fuzzy.around(x, 0.05).to_msg(), y=Fuzzy.around(y, 0.05).to_msg())


def test_the_pilot_goes_round_a_bumped_wall_past_its_end_not_past_its_last_bump():
    # bumps along a wall across the way ahead: round the bump circles alone the way
    # turns left just past the last bump; the wall goes on beyond it (2 m), and the
    # way round turns further, towards the wall's end
    nav = Decision(stamp=0, sender="communicator", resource="motion", winner="target_tracker",
                   origin="target_tracker", action=Move(direction=0.0), value=0.7)
    row = [(0.8, y) for y in (-0.9, -0.6, -0.3, 0.0, 0.3)]
    turns = {}
    for on in (False, True):
        p = Pilot({"bump_walls": on, "bump_wall_near": None, "plan_reach_m": 6.0})   # no landmark beside it
        h = Harness(p)
        h.deliver("communicator/decision", "communicator", nav)
        h.deliver("visual_memory/obstacles", "visual_memory",
                  Obstacles(stamp=0, sender="visual_memory", points=tuple(_pt(x, y) for x, y in row)))
        h.tick()
        motion = [b for b in h.take("bid") if b.resource == "motion"]
        assert motion
        turns[on] = motion[0].action.direction
        assert any(ob.key.startswith("wall") for ob in p.obstacles(0.0)) == on
    assert 0.3 < turns[False] < 1.2 and turns[True] > turns[False] + 0.3


def test_the_metric_route_goes_round_a_bumped_wall_beyond_its_bumps():
    # a known wall between landmarks 1 and 2 south of the robot makes the route metric;
    # the target 3 is ahead, past a room wall the robot bumped at x = 1.5 near y = 0
    core = MapCore({"bump_walls": True})
    core.pos = {1: (-1.0, -1.0), 2: (1.0, -1.0), 3: (4.0, 0.0)}
    core.blocked = {frozenset((1, 2))}
    core.bumps = [(1.5, y) for y in (-0.4, -0.2, 0.0, 0.2, 0.4)]
    assert core.bump_walls([(-1.0, -1.0, 1.0, -1.0)])
    r = core._metric(3, set(core.blocked))
    assert r["kind"] == "direction" and abs(r["heading"]) > 0.8   # round the wall's end, 2.4 m off
    core.p["bump_walls"] = False
    assert core._metric(3, set(core.blocked))["kind"] == "landmark"   # the bumps alone: straight on


def test_the_metric_route_takes_a_row_of_bumps_for_the_face_of_something_behind_it():
    # a known wall from landmark 1 to 2 ahead (y = 2); the target 3 behind it, beyond 1's end; the robot
    # bumped a room wall running south from beside 1 (x = -0.55), from the east (each bump's normal: west)
    core = MapCore({"route_bump_shadow": 0.0})
    core.pos = {1: (-0.4, 2.0), 2: (2.5, 2.0), 3: (-1.0, 3.2)}
    core.blocked = {frozenset((1, 2))}
    core.bumps = [(-0.55, y) for y in (-1.5, -1.0, -0.5, 0.0, 0.5, 1.0, 1.5)]
    core.bump_normals = [math.pi] * len(core.bumps)
    r = core._metric(3, set(core.blocked), bumps=True)
    assert r["kind"] == "direction" and r["heading"] < -1.2   # points: round the row's south end, then behind it
    core.p["route_bump_shadow"] = 1.5
    circles, shadows = core.bump_obstacles(3, [(-0.4, 2.0, 2.5, 2.0)])
    assert circles == [] and len(shadows) == 7
    assert all(s[2] == pytest.approx(-2.05) and s[3] == pytest.approx(s[1]) for s in shadows)  # 1.5 m west
    r = core._metric(3, set(core.blocked), bumps=True)
    assert r["kind"] == "direction" and 0.0 < r["heading"] < 1.0   # faces: round the known wall's other end
    # bumps on a located landmark's box or on a known wall are explained by them: points, no shadow
    core.bumps, core.bump_normals = [(-0.4, 1.75), (1.0, 1.9)], [math.pi / 2, math.pi / 2]
    circles, shadows = core.bump_obstacles(3, [(-0.4, 2.0, 2.5, 2.0)])
    assert len(circles) == 2 and shadows == []
    # a bump on the target's box is arriving: no obstacle at all; no normal known: away from the robot now
    core.bumps, core.bump_normals = [(-1.0, 2.95), (3.0, 0.0)], [None, None]
    circles, (s,) = core.bump_obstacles(3)
    assert circles == [] and s[:4] == pytest.approx((3.0, 0.0, 4.5, 0.0))


def test_the_map_manager_keeps_each_bumps_heading_with_it_and_bounds_the_shadows():
    from services.map_manager import MapManager

    h = Harness(MapManager())
    pts = (ObstaclePoint(x=Fuzzy.around(1.0, 0.05).to_msg(), y=Fuzzy.around(0.0, 0.05).to_msg(), normal=0.3),
           ObstaclePoint(x=Fuzzy.around(0.0, 0.05).to_msg(), y=Fuzzy.around(2.0, 0.05).to_msg()))
    h.deliver("visual_memory/obstacles", "visual_memory", Obstacles(stamp=0, sender="visual_memory", points=pts))
    core = h.service.core
    assert core.bumps == [(1.0, 0.0), (0.0, 2.0)] and core.bump_normals == [0.3, None]
    # more unexplained bumps than the route's graph may take as shadows: the nearest are shadows, the rest points
    core.pos = {3: (9.0, 0.0)}
    core.bumps = [(0.0, 1.0 + 0.2 * i) for i in range(60)]
    core.bump_normals = [math.pi / 2] * 60
    circles, shadows = core.bump_obstacles(3)
    assert len(shadows) == 48 and len(circles) == 12
    assert max(s[1] for s in shadows) < min(c[1] for c in circles)
