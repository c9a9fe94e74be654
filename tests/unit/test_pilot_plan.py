"""The Pilot's way round the known grown obstacles (services.core.plan.py), and its back-off after a bump."""
from __future__ import annotations

import math

import pytest
import shapely
from shapely.geometry import LineString, Point

from schemas.messages import Decision, Move, Obstacles, ObstaclePoint
from services.core.fuzzy import Fuzzy
from services.pilot import Pilot
from services.core.plan import plan
from services.runtime.testing import Harness

pytestmark = pytest.mark.unit


def _enters(circles, capsules, pts) -> bool:
    """Does the polyline from the origin through ``pts`` enter an obstacle (shrunk by 1 mm)?"""
    shapes = [Point(x, y).buffer(r - 1e-3) for x, y, r in circles if math.hypot(x, y) > r]
    shapes += [LineString([(a, b), (c, d)]).buffer(r - 1e-3) for a, b, c, d, r in capsules]
    line = LineString([(0.0, 0.0), *pts])
    return any(s.intersects(line) for s in shapes)


def test_a_clear_way_is_straight():
    p = plan([(1.0, 2.0, 0.5)], [], (3.0, 0.0))
    assert p.straight and p.side == 0 and p.direction == pytest.approx(0.0) and p.length == pytest.approx(3.0)
    assert plan([], [], (0.0, 2.0)).direction == pytest.approx(math.pi / 2)


def test_a_row_of_bumps_is_gone_round_at_its_nearer_end_without_entering_it():
    # a row from y=-0.6 to y=1.6 across the way at x=1: the right end is nearer
    row = [(1.0, y, 0.5) for y in (-0.6, -0.2, 0.2, 0.6, 1.0, 1.4, 1.6)]
    p = plan(row, [], (3.0, 0.0))
    assert p is not None and not p.straight
    assert p.side == -1 and p.direction < -0.5
    assert not _enters(row, [], p.waypoints)
    # the plain shortest way is round the right end; it must be longer than the straight line
    assert 3.0 < p.length < 5.0
    # held on the left with a high enough cost, the way goes round the left end instead
    q = plan(row, [], (3.0, 0.0), prefer_side=1, side_cost=5.0)
    assert q.side == 1 and not _enters(row, [], q.waypoints) and q.length > p.length


def test_a_pocket_of_boxes_is_left_the_way_it_opens():
    # a U of bumps round the robot, open behind it: the way out is backwards, then round
    u = [(0.8, y, 0.45) for y in (-0.8, -0.4, 0.0, 0.4, 0.8)] + [(x, s * 1.0, 0.45) for x in (0.0, 0.4) for s in (1, -1)]
    p = plan(u, [], (3.0, 0.0))
    assert p is not None and math.cos(p.direction) < 0.0
    assert not _enters(u, [], p.waypoints)


def test_a_wall_capsule_is_gone_round_and_an_enclosed_goal_has_no_way():
    wall = [(1.0, -1.5, 1.0, 0.8, 0.45)]
    p = plan([], wall, (3.0, 0.0))
    assert p.side == 1 and not _enters([], wall, p.waypoints)
    # a goal in the hole of a closed ring of obstacles: no way in
    ring = [(3.0 + 0.6 * math.cos(a), 0.6 * math.sin(a), 0.4) for a in [k * math.tau / 12 for k in range(12)]]
    assert plan(ring, [], (3.0, 0.0)) is None


def test_a_goal_inside_an_obstacle_moves_to_its_edge():
    p = plan([(2.0, 0.0, 0.5)], [], (2.1, 0.0))
    end = p.waypoints[-1]
    assert math.hypot(end[0] - 2.0, end[1]) >= 0.5 and math.hypot(end[0] - 2.1, end[1]) < 0.6
    assert not _enters([(2.0, 0.0, 0.5)], [], p.waypoints)


def test_a_way_inside_a_ring_bends_round_what_sticks_into_it():
    # the robot in the hole of a ring of obstacles, a spur from the ring between it and the goal
    ring = [(2.2 * math.cos(a), 2.2 * math.sin(a), 0.4) for a in [k * math.tau / 36 for k in range(36)]]
    spur = [(0.9, y, 0.3) for y in (-0.4, -0.8, -1.2, -1.6)]
    p = plan(ring + spur, [], (1.5, -1.0))
    assert p is not None and not p.straight and p.side == 1
    assert not _enters(ring + spur, [], p.waypoints)


def test_the_robot_inside_a_bumped_points_circle_leaves_round_it():
    # just bumped: the point 0.3 m ahead, grown by 0.5 m; the way to a goal behind it goes round, not through
    bump = (0.3, 0.05, 0.5)
    p = plan([bump], [], (3.0, 0.0))
    assert p is not None and not p.straight and abs(p.direction) > math.radians(30)
    # never nearer the bumped point than the robot is now
    assert not _enters([(0.3, 0.05, math.hypot(0.3, 0.05) - 0.02)], [], p.waypoints)
    assert plan([bump], [], (0.0, 0.0)).length == 0.0  # at the goal already


def test_only_the_nearest_obstacles_count():
    row = [(1.0, -4.0 + 0.08 * k, 0.5) for k in range(200)]  # 16 m of bumps 8 cm apart
    p = plan(row, [], (3.0, 0.0), reach=20.0)
    assert p is not None and not _enters(row[:96], [], p.waypoints)  # the 96 nearest count
    every = plan(row, [], (3.0, 0.0), reach=20.0, most=len(row))
    assert p.corners < every.corners  # the graph is bounded, however many bumps are remembered
    few = plan(row, [], (3.0, 0.0), reach=20.0, most=10)
    assert few.corners < p.corners and few.length < p.length


def _pt(x, y):
    return ObstaclePoint(x=Fuzzy.around(x, 0.05).to_msg(), y=Fuzzy.around(y, 0.05).to_msg())


def test_the_pilot_keeps_to_the_way_round_until_the_straight_way_is_clear():
    nav = Decision(stamp=0, sender="communicator", resource="motion", winner="target_tracker",
                   origin="target_tracker", action=Move(direction=0.0), value=0.7)
    row = [(0.7, y) for y in (-0.6, -0.3, 0.0, 0.3, 0.6, 0.9, 1.2)]
    for plan_on in (True, False):
        p = Pilot({"plan": plan_on})
        h = Harness(p)
        h.deliver("communicator/decision", "communicator", nav)
        h.deliver("visual_memory/obstacles", "visual_memory",
                  Obstacles(stamp=0, sender="visual_memory", points=tuple(_pt(x, y) for x, y in row)))
        h.tick()
        motion = [b for b in h.take("bid") if b.resource == "motion"]
        assert motion and motion[0].value == pytest.approx(0.95)
        if plan_on:  # round the row's nearer (right) end
            assert motion[0].action.direction < -0.5 and p.planning
    # ahead of the row's end the way ahead is clear of the look-ahead but not of the row: the way round holds
    p = Pilot()
    h = Harness(p)
    h.deliver("communicator/decision", "communicator", nav)
    h.deliver("visual_memory/obstacles", "visual_memory",
              Obstacles(stamp=0, sender="visual_memory", points=tuple(_pt(x, y) for x, y in row)))
    h.tick()
    h.take("bid")
    far = [(1.5, y) for _, y in row]  # the row now 1.5 m ahead: beyond the look-ahead, still across the way
    h.deliver("visual_memory/obstacles", "visual_memory",
              Obstacles(stamp=0, sender="visual_memory", points=tuple(_pt(x, y) for x, y in far)))
    h.tick()
    motion = [b for b in h.take("bid") if b.resource == "motion"]
    assert motion and motion[0].action.direction < -0.3
    # once the row is out of the way, nothing is bid
    h.deliver("visual_memory/obstacles", "visual_memory",
              Obstacles(stamp=0, sender="visual_memory", points=tuple(_pt(x, y + 3.5) for x, y in far)))
    h.tick()
    assert not [b for b in h.take("bid") if b.resource == "motion"] and not p.planning


def test_after_a_bump_the_pilot_backs_away_for_backoff_s_then_drives_on():
    from schemas.messages import BumperContact

    for side, sign in (("front", -1.0), ("rear", 1.0)):
        p = Pilot()
        h = Harness(p)

        def drive(t):
            h.now = t
            h.deliver("coordinator/decision", "coordinator",
                      Decision(stamp=t, sender="coordinator", resource="motion", winner="target_tracker",
                               action=Move(direction=0.0), value=0.7))
            h.tick()
            return h.last("cmd_vel").v

        assert drive(0.0) == pytest.approx(p.p.max_speed)
        h.now = 0.1
        h.deliver("base/bumper", "base", BumperContact(stamp=0.1, sender="base", side=side, x=sign * -0.25, y=0.0))
        assert drive(0.1) == pytest.approx(sign * p.p.backoff_speed)  # away from the contact
        assert drive(0.1 + p.p.backoff_s - 0.05) == pytest.approx(sign * p.p.backoff_speed)
        assert drive(0.1 + p.p.backoff_s + 0.05) == pytest.approx(p.p.max_speed)  # the back-off is over
