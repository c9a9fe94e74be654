"""The agents' logic, with no transport: bidding functions and behaviours
(each service driven by services/runtime/testing.py's Harness)."""
from __future__ import annotations

import math

import pytest

from schemas.messages import (BumperContact, Decision, LandmarkSighting, LandmarkTarget, MapReply, DivertingTarget,
                              Move, Odometry, Sightings, TargetAnnouncement, TargetStatus)
from services.core.fuzzy import Fuzzy, imprecision, wrap_atan2
from services.pilot import Pilot
from services.pilot.avoid import Capsule, Circle, avoid, blocks, linear_obstacles
from services.rescuer import NONEXISTENT, Rescuer
from services.risk_manager import risk
from services.runtime.bus import LocalBus
from services.runtime.node import Node
from services.target_tracker import TargetTracker
from services.visual_memory import VisualMemory
from services.map_manager.topo import diverting_target
from services.map_manager.triangulation import Triangulation
from services.runtime.testing import Harness
from tests.support.figures import FIG11, FIG11_REGIONS


def sighting(code, d, h, spread_d=0.05, spread_h=0.02, source="vision"):
    D, H = Fuzzy.around(d, spread_d), Fuzzy.around(h, spread_h)
    return LandmarkSighting(code=code, distance=D.to_msg(), heading=H.to_msg(), source=source)


def odom(dx=0.0, dy=0.0, dyaw=0.0, s=(0.002, 0.002, 0.003), now=0.0):
    return Odometry(stamp=now, sender="base", dx=Fuzzy.around(dx, s[0]).to_msg(), dy=Fuzzy.around(dy, s[1]).to_msg(),
                    dyaw=Fuzzy.around(dyaw, s[2]).to_msg(), dt=0.05)


# ------------------------------------------------------------ Target Tracker
def test_target_tracker_bids_follow_equations_6_to_8():
    tt = TargetTracker({"kappa1": 0.7, "kappa2": 0.6, "alpha": 2.0, "beta": 1.0})
    for imp in (0.0, 0.1, 0.5, 0.9, 1.0):
        assert tt.move_bid(imp) == pytest.approx(0.7 * (1 - imp ** 0.5))
        assert tt.look_bid(imp) == pytest.approx(0.6 * math.sin(math.pi * imp))
    assert tt.imprecision_of(math.pi) == pytest.approx(0.5)
    assert TargetTracker({"beta": 2.0}).imprecision_of(math.pi) == pytest.approx(0.25)


def test_target_tracker_in_view_then_remembered_then_lost():
    tt = TargetTracker({"location_timeout_s": 1.0, "beta": 1.0})  # eq. (6) with beta 1: eps itself
    h = Harness(tt)
    kappa1 = tt.p.kappa1
    h.deliver("rescuer/target", "rescuer",
              TargetAnnouncement(stamp=0, sender="rescuer", target=LandmarkTarget(code=7), goal=7))
    h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(7, 3.0, 0.4),)))
    h.tick()
    st = h.take("tracking")[-1]
    assert st.imprecision == 0.0 and st.heading == pytest.approx(0.4)
    bids = h.take("nav_bid")
    move = [b for b in bids if b.resource == "motion"][0]
    assert move.value == pytest.approx(kappa1) and move.action.direction == pytest.approx(0.4)
    # later, only the memory knows it: eps is its heading's 70% cut
    h.now = 0.5
    h.deliver("visual_memory/sightings", "visual_memory",
              Sightings(stamp=0.5, sender="visual_memory", sightings=(sighting(7, 2.9, 0.5, spread_h=0.5, source="memory"),)))
    h.tick()
    st = h.take("tracking")[-1]
    assert st.imprecision == pytest.approx(2 * 0.5 * 0.3 / (2 * math.pi), rel=1e-3)
    assert [b for b in h.take("nav_bid") if b.resource == "motion"][0].value < kappa1
    h.now = 2.0  # nothing for longer than the time limit
    h.tick()
    assert h.take("tracking")[-1].imprecision == 1.0
    assert not [b for b in h.take("nav_bid") if b.resource == "motion"]


def test_target_tracker_at_target_and_edge_crossing():
    tt = TargetTracker({"target": 7, "delta": 1.2, "phi": 0.5})
    h = Harness(tt)
    near = sighting(7, 0.55, 0.0, spread_d=0.1)  # 0.5-cut upper bound 0.6 < 1.2*0.5 + 0.15
    h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(near,)))
    h.tick()
    assert h.take("tracking")[-1].at_target
    assert any(b.action.kind == "stop" for b in h.take("nav_bid"))
    # an edge: left landmark 1 ahead-left, right landmark 2 ahead-right: not crossed yet
    h.deliver("rescuer/target", "rescuer", TargetAnnouncement(
        stamp=0, sender="rescuer", target={"kind": "edge", "left": 1, "right": 2}, goal=7))
    view = (sighting(1, 2.0, 0.5), sighting(2, 2.0, -0.5))
    h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=view))
    h.tick()
    st = h.take("tracking")[-1]
    assert not st.at_target and st.heading == pytest.approx(0.0, abs=1e-9)
    # past the edge the landmarks are behind: the robot is left of the line 1 -> 2
    view = (sighting(1, 2.0, 2.6), sighting(2, 2.0, -2.6))
    h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=view))
    h.tick()
    assert h.take("tracking")[-1].at_target



def test_target_tracker_arrives_by_touching_the_target_box_only():
    """Beyond the paper: a front bump on the target's box, as estimated, is arriving; a bump on
    anything else (a box beside the target, a bump behind) is not, and nor is an old bump."""
    from schemas.messages import BumperContact

    tt = TargetTracker({"target": 7, "label_scales": {"7": 2.0}})
    h = Harness(tt)
    # remembered 0.75 m ahead (the centre of a double-size box, half side 0.3): too loose to judge by distance
    far = sighting(7, 0.75, 0.0, spread_d=0.4, source="memory")

    def tracking_after(contact=None, age=0.0):
        h.deliver("visual_memory/sightings", "visual_memory",
                  Sightings(stamp=h.ctx.now, sender="visual_memory", sightings=(far,)))
        if contact is not None:
            h.deliver("base/bumper", "base", BumperContact(stamp=h.ctx.now, sender="base", side=contact[0],
                                                         x=contact[1], y=contact[2]))
            h.advance(age)
        h.tick()
        return h.take("tracking")[-1]

    assert not tracking_after().at_target                             # the distance alone does not say
    assert not tracking_after(("front", 0.25, 0.9)).at_target        # a box 0.9 m to the left: not the target
    assert not tracking_after(("rear", -0.25, 0.0)).at_target        # behind
    assert not tracking_after(("front", 0.25, 0.0), age=0.5).at_target  # too old
    st = tracking_after(("front", 0.25, 0.05))                        # on the box: arrived
    assert st.at_target and tt.status_extra()["touch_arrivals"] == 1
    assert any(b.action.kind == "stop" for b in h.take("nav_bid"))
    off = TargetTracker({"target": 7, "label_scales": {"7": 2.0}, "touch_arrival": False})
    h = Harness(off)
    assert not tracking_after(("front", 0.25, 0.05)).at_target


def test_target_tracker_keeps_the_camera_on_a_near_target():
    """Beyond the paper: within slow_distance the Target Tracker's look bid is approach_look_max,
    above the Risk Manager's random looks (gamma_r), and tilted to the label it measured."""
    import math as _m

    from services.risk_manager import RiskManagerParams

    tt = TargetTracker({"target": 7})
    h = Harness(tt)
    for d, want in ((3.0, False), (1.5, True)):
        s = LandmarkSighting(code=7, distance=Fuzzy.around(d, 0.05).to_msg(), heading=Fuzzy.around(0.2, 0.02).to_msg(),
                             source="vision", elevation=_m.atan2(0.6, d))
        h.deliver("vision/sightings", "vision", Sightings(stamp=h.ctx.now, sender="vision", sightings=(s,)))
        h.tick()
        looks = [b for b in h.take("nav_bid") if b.resource == "camera"]
        high = bool(looks) and looks[-1].value >= tt.p.approach_look_max > RiskManagerParams().gamma_r
        assert high is want, (d, looks)
    assert looks[-1].action.tilt == pytest.approx(_m.atan2(0.6, 1.5), abs=1e-6)
    # the status carries that tilt, for the Rescuer's scan when the target is lost
    (st,) = h.take("tracking")[-1:]
    assert st.tilt == pytest.approx(_m.atan2(0.6, 1.5), abs=1e-6)


# ------------------------------------------------------------ Visual Memory
def test_visual_memory_keeps_a_landmark_out_of_view_until_too_imprecise():
    vm = VisualMemory({"forget_imprecision": 0.3, "odometry_steps": "add"})  # the paper's sum: forgotten sooner
    h = Harness(vm)
    h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(4, 2.0, 0.0),)))
    alive, imps = 0, []
    for k in range(400):  # the camera looks away; the robot turns on the spot
        h.deliver("base/odom", "base", odom(dyaw=0.05, s=(0.002, 0.002, 0.004)))
        h.tick()
        out = h.take("sightings")[-1].sightings
        if not out:
            break
        alive += 1
        imps.append(out[0].imprecision)
        assert out[0].source == "memory"
    assert 5 < alive < 400, alive  # kept for a while, then forgotten
    assert imps == sorted(imps) and imps[-1] <= 0.3
    # the heading follows the turn: 0.05 rad a step to the right
    vm2 = VisualMemory()
    h2 = Harness(vm2)
    h2.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(4, 2.0, 0.0),)))
    for _ in range(4):
        h2.deliver("base/odom", "base", odom(dyaw=0.05))
    d, hd = vm2.landmarks[4].polar()
    assert hd.mid == pytest.approx(-0.2, abs=1e-6) and d.mid == pytest.approx(2.0, abs=1e-6)


def test_visual_memory_imprecision_grows_faster_when_turning():
    def after(dx, dyaw, s):
        vm = VisualMemory()
        h = Harness(vm)
        h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(4, 2.0, 0.0),)))
        for _ in range(20):
            h.deliver("base/odom", "base", odom(dx=dx, dyaw=dyaw, s=s))
        return imprecision(*vm.landmarks[4].polar())
    straight = after(0.02, 0.0, (0.001, 0.0005, 0.0005))
    turning = after(0.0, 0.05, (0.0005, 0.0005, 0.004))
    assert turning > straight


def test_visual_memory_adds_step_spreads_or_sums_them_in_quadrature():
    """The paper's fuzzy sum adds every odometry step's spread; with
    ``odometry_steps: independent`` they add in quadrature, as independent
    errors do: after n equal steps sqrt(n) times one step's, not n times."""
    def err_after(mode, n):
        vm = VisualMemory({"odometry_steps": mode})
        h = Harness(vm)
        h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(4, 2.0, 0.0),)))
        for _ in range(n):
            h.deliver("base/odom", "base", odom(dx=0.02, s=(0.003, 0.001, 0.0)))
        return vm.landmarks[4].err[0]
    one = err_after("add", 1)
    assert err_after("independent", 1) == pytest.approx(one)
    assert err_after("add", 100) == pytest.approx(100 * one)
    assert err_after("independent", 100) == pytest.approx(10 * one)
    # a fresh sighting starts the sum again
    vm = VisualMemory({"odometry_steps": "independent"})
    h = Harness(vm)
    for k in range(2):
        h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(4, 2.0, 0.0),)))
        for _ in range(4):
            h.deliver("base/odom", "base", odom(dx=0.02, s=(0.003, 0.001, 0.0)))
        assert vm.landmarks[4].err[0] == pytest.approx(2 * one)
    with pytest.raises(Exception):
        VisualMemory({"odometry_steps": "sometimes"})


def test_visual_memory_remembers_bumps_once():
    vm = VisualMemory()
    h = Harness(vm)
    for _ in range(5):
        h.deliver("base/bumper", "base", BumperContact(stamp=0, sender="base", side="front", x=0.26, y=0.1))
    h.tick()
    assert len(h.take("obstacles")[-1].points) == 1


def test_visual_memory_publishes_where_each_bump_was_made_from_turning_with_the_robot():
    vm = VisualMemory()
    h = Harness(vm)
    h.deliver("base/bumper", "base", BumperContact(stamp=0, sender="base", side="front", x=0.26, y=0.1))
    h.tick()
    (p,) = h.take("obstacles")[-1].points
    assert p.normal == pytest.approx(math.atan2(0.1, 0.26))
    for _ in range(10):  # the robot turns 0.5 rad left on the spot: the bump, and the way to it then, turn right
        h.deliver("base/odom", "base", odom(dyaw=0.05))
    h.tick()
    (p,) = h.take("obstacles")[-1].points
    assert p.normal == pytest.approx(math.atan2(0.1, 0.26) - 0.5, abs=1e-9)
    assert math.atan2(Fuzzy.from_msg(p.y).mid, Fuzzy.from_msg(p.x).mid) == pytest.approx(p.normal, abs=1e-9)
    n0 = p.normal
    for _ in range(10):  # a step sideways moves the bump, and its bearing, not the way it was made from
        h.deliver("base/odom", "base", odom(dy=0.05))
    h.tick()
    (p,) = h.take("obstacles")[-1].points
    assert p.normal == pytest.approx(n0, abs=1e-9)
    assert abs(math.atan2(Fuzzy.from_msg(p.y).mid, Fuzzy.from_msg(p.x).mid) - n0) > 0.5
    # a bump behind, turned past +-pi: wrapped into the contract's range
    h.deliver("base/bumper", "base", BumperContact(stamp=0, sender="base", side="rear", x=-0.26, y=0.05))
    for _ in range(8):
        h.deliver("base/odom", "base", odom(dyaw=-0.05))
    h.tick()
    rear = h.take("obstacles")[-1].points[-1]
    assert rear.normal == pytest.approx(math.atan2(0.05, -0.26) + 0.4 - 2 * math.pi, abs=1e-9)


def test_visual_memory_keeps_a_bump_by_its_landmark_and_places_it_again_from_a_sighting():
    def run(params):
        vm = VisualMemory({"odometry_steps": "add", **params})  # the paper's sum: odometry forgets within 1.2 m here
        h = Harness(vm)
        h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(4, 1.2, 0.0),)))
        h.deliver("base/bumper", "base", BumperContact(stamp=0, sender="base", side="front", x=0.26, y=0.5))
        counts = []
        for _ in range(60):  # the robot drives 1.2 m back: odometry alone forgets the bump (error past 2 m)
            h.deliver("base/odom", "base", odom(dx=-0.02, s=(0.04, 0.04, 0.001)))
            h.tick()
            counts.append(len(h.take("obstacles")[-1].points))
        # the landmark seen again, 2.4 m ahead: the bump is where it was beside it
        h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(4, 2.4, 0.0),)))
        h.tick()
        return vm, counts, h.take("obstacles")[-1].points
    vm, counts, pts = run({})
    assert counts[0] == 1 and counts[-1] == 0 and pts == ()            # the paper's memory: forgotten for good
    vm, counts, pts = run({"anchor_reach": 1.5})
    assert counts[0] == 1 and counts[-1] == 0                         # out of odometry's reach, unpublished ...
    (p,) = pts                                                        # ... and back with the landmark
    assert Fuzzy.from_msg(p.x).mid == pytest.approx(0.26 + 1.2, abs=1e-6)
    assert Fuzzy.from_msg(p.y).mid == pytest.approx(0.5, abs=1e-6)
    assert vm.obstacles[0].anchor == 4 and vm.obstacles[0].err[0] < 0.5
    # a landmark too far from the bump anchors nothing
    vm2 = VisualMemory({"anchor_reach": 0.5})
    h2 = Harness(vm2)
    h2.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(4, 3.0, 0.0),)))
    h2.deliver("base/bumper", "base", BumperContact(stamp=0, sender="base", side="front", x=0.26, y=0.5))
    assert vm2.obstacles[0].anchor is None


# ------------------------------------------------------------ Risk Manager
def test_risk_equation_9():
    assert risk(0, 0, 0, 0, 1, 1) == 1.0
    assert risk(6, 0, 1.0, 0.0, 1, 1) == 0.0
    assert risk(3, 3, 0.8, 0.5, 1, 1) == pytest.approx(1 - (0.8 * 0.5 + 0.5 * 0.5))
    assert risk(3, 0, 1.0, 0, 2.0, 1) == pytest.approx(0.75)


# ------------------------------------------------------------ Pilot
def test_grown_obstacle_is_passed_tangentially():
    ob = Circle(1.0, 0.0, 0.5, "a")
    assert blocks(ob, 0.0, 1.0) and not blocks(ob, 0.0, 0.4)  # beyond the look-ahead
    ob_, direction, side = avoid([ob], 0.0, 1.0)
    tangent = math.asin(0.5 / 1.0)
    assert abs(direction) == pytest.approx(tangent, abs=math.radians(5.01))
    assert not blocks(ob, direction, 1.0)
    assert avoid([ob], math.pi / 2, 1.0) is None  # safe: no bid
    # keep the side chosen before
    assert avoid([ob], 0.0, 1.0, prefer_side=-1)[2] == -1
    # inside a grown obstacle: only directions away from it are free
    inside = Circle(0.2, 0.0, 0.5, "b")
    _, d2, _ = avoid([inside], 0.0, 1.0)
    assert math.cos(d2) <= 0.0 + 1e-9
    # a capsule (a blocked edge) across the way
    cap = Capsule(0.8, -2.0, 0.8, 2.0, 0.5, "e")
    assert blocks(cap, 0.0, 0.5)


def test_pilot_bids_to_avoid_below_one_and_nothing_when_safe():
    p = Pilot()
    h = Harness(p)
    nav = Decision(stamp=0, sender="communicator", resource="motion", winner="target_tracker",
                   origin="target_tracker", action=Move(direction=0.0), value=0.7)
    h.deliver("communicator/decision", "communicator", nav)
    h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(3, 0.9, 0.0),)))
    h.tick()
    motion = [b for b in h.take("bid") if b.resource == "motion"]
    assert motion and motion[0].value == pytest.approx(0.95) and motion[0].value < 1.0
    assert abs(motion[0].action.direction) > 0.3
    # the landmark to the side: safe, no motion bid
    p2 = Pilot()
    h2 = Harness(p2)
    h2.deliver("communicator/decision", "communicator", nav)
    h2.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(3, 0.9, 1.5),)))
    h2.tick()
    assert not [b for b in h2.take("bid") if b.resource == "motion"]


def test_linear_obstacle_from_a_series_of_bumps_between_two_landmarks():
    lms = {1: (1.0, -1.0), 2: (1.0, 1.0), 3: (3.0, 0.0)}
    bumps = [(1.0, -0.4), (1.05, 0.1), (0.95, 0.55)]
    assert linear_obstacles(bumps, lms, tol=0.3, max_gap=0.7, min_points=3) == [(1, 2)]
    assert linear_obstacles(bumps[:2], lms, tol=0.3, max_gap=0.7, min_points=3) == []
    spread = [(1.0, -0.9), (1.0, 0.0), (1.0, 0.9)]  # gaps of 0.9 m: separate obstacles
    assert linear_obstacles(spread, lms, tol=0.3, max_gap=0.7, min_points=3) == []
    # a pair from one end that passes near the same bumps (0.05-0.25 m off): the nearer line is the wall,
    # unless the other is preferred (a map edge) by more than the difference
    lms = {1: (1.0, -1.0), 2: (1.0, 1.0), 4: (1.5, 1.5)}
    bumps = [(1.0, -0.6), (1.02, -0.2), (1.0, 0.2)]
    assert linear_obstacles(bumps, lms, tol=0.3, max_gap=0.7, min_points=3) == [(1, 2)]
    pref = {frozenset((1, 4))}
    assert linear_obstacles(bumps, lms, tol=0.3, max_gap=0.7, min_points=3, prefer=pref, prefer_margin=0.05) == [(1, 2)]
    assert linear_obstacles(bumps, lms, tol=0.3, max_gap=0.7, min_points=3, prefer=pref, prefer_margin=0.5) == [(1, 4)]


def test_pilot_look_ahead_bid_equation_5():
    p = Pilot({"max_dist_not_looking": 2.0, "exp": 2.0, "look_bid_max": 0.9})
    p.dist_since_look = 1.0
    assert p.look_ahead_bid() == pytest.approx(0.25)
    p.dist_since_look = 10.0
    assert p.look_ahead_bid() == pytest.approx(0.9)


# ------------------------------------------------------------ Rescuer
def _status(target, imp, at=False):
    return TargetStatus(stamp=0, sender="target_tracker", target=target, imprecision=imp, at_target=at)


def test_rescuer_scans_first_then_announces_the_target():
    r = Rescuer({"target": 7, "scan_dwell_s": 0.5, "scan_pans_deg": (0, 90, -90)})
    h = Harness(r)
    omega = r.p.omega
    pans = []
    while h.now < 2.0:
        h.tick()
        bids = h.take("nav_bid")
        assert not h.take("target") or h.now >= 1.5
        pans += [b.action.pan for b in bids if b.resource == "camera"]
        assert all(b.value == pytest.approx(omega) for b in bids)
        assert all(b.action.kind == "stop" for b in bids if b.resource == "motion")
        h.advance(0.1)
    assert sorted(set(round(p, 3) for p in pans)) == sorted({0.0, round(math.pi / 2, 3), round(-math.pi / 2, 3)})
    assert r.current == LandmarkTarget(code=7) and r.state == "navigate"


def test_rescuer_diverting_targets_direction_device_and_turn_around():
    r = Rescuer({"target": 7})
    h = Harness(r)
    r.state = "navigate"
    r.current = LandmarkTarget(code=7)
    from schemas.messages import BlockedEdge

    h.deliver("pilot/blocked_edge", "pilot", BlockedEdge(stamp=0, sender="pilot", a=1, b=2))
    req = h.take("map_request")[-1]
    assert req.kind == "diverting_target" and req.target == 7
    h.deliver("map_manager/reply", "map_manager", MapReply(
        stamp=0, sender="map_manager", request_id=req.request_id, requester="rescuer", kind="diverting_target",
        diverting=DivertingTarget(kind="direction", heading=1.0)))
    ann = h.take("target")[-1]
    assert ann.target == LandmarkTarget(code=NONEXISTENT) and ann.diverting == 1
    h.tick()
    move = [b for b in h.take("nav_bid") if b.resource == "motion"][0]
    assert move.action.direction == pytest.approx(1.0)
    # the phantom target cannot be located: imprecision 1 wakes the Rescuer, which asks again
    h.now = r.p.direction_time_s + 0.1
    h.tick()
    for _ in range(15):
        h.deliver("target_tracker/tracking", "target_tracker", _status(LandmarkTarget(code=NONEXISTENT), 1.0))
        h.advance(0.1)
        h.tick()
    req2 = h.take("map_request")[-1]
    assert req2.target == 7
    # no diverting target: turn around by pi +- pi/6
    h.deliver("map_manager/reply", "map_manager", MapReply(
        stamp=0, sender="map_manager", request_id=req2.request_id, requester="rescuer", kind="diverting_target",
        diverting=DivertingTarget(kind="none", reason="no map")))
    assert r.state == "turn"
    assert abs(abs(r.turn_goal - r.yaw) - math.pi) <= math.pi / 6 + 1e-9 or \
        abs(abs(r.turn_goal - r.yaw) - math.pi) >= 2 * math.pi - math.pi / 6 - 1e-9


def test_rescuer_gives_up_a_way_that_makes_no_progress_and_turns_around():
    """progress_time_s: following a direction that leads nowhere (the map
    answering the same way again and again while the robot stays put) is
    given up on after that long: the Rescuer turns around (5.4).  Moving
    on, or stopping on purpose to scan, is not a lack of progress."""
    r = Rescuer({"target": 7, "progress_time_s": 10.0, "progress_radius_m": 0.5})
    h = Harness(r)
    h.tick()
    r.state, r.current = "navigate", LandmarkTarget(code=7)
    from schemas.messages import BlockedEdge

    h.deliver("pilot/blocked_edge", "pilot", BlockedEdge(stamp=0, sender="pilot", a=1, b=2))
    _direction_reply(h, r, 0.0)
    assert r.state == "direction"
    # moving on along it: 0.3 m a second, never stuck
    while h.now < 12.0:
        h.deliver("base/odom", "base", odom(dx=0.03, now=h.now))
        h.tick()
        if r.state == "asking":
            _direction_reply(h, r, 0.0)
        h.advance(0.1)
    assert r.no_progress == 0 and r.state in ("direction", "navigate", "asking")
    # then pushing against something that does not give: 2 cm back and forth
    t0 = h.now
    while h.now < t0 + 12.0 and r.state != "turn":
        h.deliver("base/odom", "base", odom(dx=0.02 if int(h.now * 10) % 2 else -0.02, now=h.now))
        h.tick()
        if r.state == "asking":
            _direction_reply(h, r, 0.0)
        h.advance(0.1)
    assert r.state == "turn" and r.no_progress == 1
    assert 8.0 <= h.now - t0 <= 11.0  # 10 s after the last 0.5 m made, a little before t0
    assert LandmarkTarget(code=NONEXISTENT) in r.failed
    # a new diverting target is a new way: the time stuck before it does not count against it
    r3 = Rescuer({"target": 7, "progress_time_s": 10.0})
    h3 = Harness(r3)
    h3.tick()
    r3.state, r3.current = "navigate", LandmarkTarget(code=7)
    _stand_still(h3, 9.0)
    h3.deliver("pilot/blocked_edge", "pilot", BlockedEdge(stamp=0, sender="pilot", a=1, b=2))
    _landmark_reply(h3, 18)
    assert r3.current == LandmarkTarget(code=18)
    t1 = h3.now
    _stand_still(h3, t1 + 5.0)
    assert r3.no_progress == 0 and r3.current == LandmarkTarget(code=18)
    _stand_still(h3, t1 + 11.0, until=lambda: r3.no_progress > 0)
    assert r3.no_progress == 1 and r3.state == "turn"
    # a scan stands still on purpose: no progress is asked of it
    r2 = Rescuer({"target": 7, "progress_time_s": 1.0})
    h2 = Harness(r2)
    while h2.now < 5.0:
        h2.tick()
        h2.advance(0.1)
    assert r2.state == "scan" and r2.no_progress == 0


def _stand_still(h, t_end, until=lambda: False):
    """Tick at 10 Hz with odometry that does not move, up to ``t_end`` or ``until()``."""
    while h.now < t_end and not until():
        h.deliver("base/odom", "base", odom(now=h.now))
        h.tick()
        h.advance(0.1)


def _direction_reply(h, r, heading):
    req = h.take("map_request")[-1]
    h.deliver("map_manager/reply", "map_manager", MapReply(
        stamp=0, sender="map_manager", request_id=req.request_id, requester="rescuer", kind="diverting_target",
        diverting=DivertingTarget(kind="direction", heading=heading)))


def _phantom_lost(h, r):
    """The phantom target's imprecision stays at 1 until the Rescuer asks again."""
    h.advance(max(0.0, r.state_t + r.p.direction_time_s + 0.1 - h.now))
    for _ in range(30):
        h.tick()
        if r.state == "asking":
            return
        h.deliver("target_tracker/tracking", "target_tracker", _status(LandmarkTarget(code=NONEXISTENT), 1.0))
        h.advance(0.1)
    raise AssertionError("the Rescuer did not ask again")


def test_rescuer_keeps_a_direction_the_map_reverses_unless_blocked_that_way():
    from schemas.messages import BlockedEdge

    r = Rescuer({"target": 7, "commit_s": 20.0, "reverse_deg": 120.0, "progress_time_s": 0})  # it stands still
    h = Harness(r)
    h.tick()  # started
    r.state, r.current = "navigate", LandmarkTarget(code=7)
    h.deliver("pilot/blocked_edge", "pilot", BlockedEdge(stamp=0, sender="pilot", a=1, b=2))
    _direction_reply(h, r, 1.0)
    assert r.diverting == 1 and r.direction_goal == pytest.approx(1.0)
    # the map now says the other way round (yaw is still 0): kept, not a new diverting target
    _phantom_lost(h, r)
    _direction_reply(h, r, 1.0 - math.pi + 0.2)
    assert r.state == "direction" and r.diverting == 1 and r.direction_goal == pytest.approx(1.0)
    # a turn of 90 degrees is no reversal: taken, a new diverting target
    _phantom_lost(h, r)
    _direction_reply(h, r, 1.0 - math.pi / 2)
    assert r.diverting == 2 and r.direction_goal == pytest.approx(1.0 - math.pi / 2)
    # blocked that way (a linear obstacle found): the reversal is taken
    h.advance(r.p.direction_time_s + 0.1)
    h.tick()
    assert r.state == "navigate"
    h.deliver("pilot/blocked_edge", "pilot", BlockedEdge(stamp=0, sender="pilot", a=3, b=4))
    assert r.state == "asking"
    _direction_reply(h, r, 1.0 + math.pi / 2)
    assert r.diverting == 3 and r.direction_goal == pytest.approx(wrap_atan2(1.0 + math.pi / 2))
    # after commit_s, a reversal is taken too
    h.advance(r.p.commit_s + 1.0)
    _phantom_lost(h, r)
    _direction_reply(h, r, wrap_atan2(1.0 + math.pi / 2 + math.pi - 0.1))
    assert r.diverting == 4


def _landmark_reply(h, code):
    req = h.take("map_request")[-1]
    h.deliver("map_manager/reply", "map_manager", MapReply(
        stamp=0, sender="map_manager", request_id=req.request_id, requester="rescuer", kind="diverting_target",
        diverting=DivertingTarget(kind="landmark", code=code)))
    return req


@pytest.mark.parametrize("reask", [False, True])
def test_rescuer_given_a_target_it_gave_up_on_asks_without_it_once_then_turns_around(reask):
    r = Rescuer({"target": 7, "reask_failed": reask})
    h = Harness(r)
    h.tick()  # started
    r.state, r.current = "navigate", LandmarkTarget(code=7)
    r.ask(h.ctx, failed=False, blocked=True)
    _landmark_reply(h, 18)
    assert r.current == LandmarkTarget(code=18) and r.state == "navigate" and r.diverting == 1
    r.ask(h.ctx, failed=True, blocked=True)            # blocked on the way to 18: given up on
    req = _landmark_reply(h, 18)                       # ... and the map answers 18 again
    assert 18 not in req.skip
    if not reask:
        assert r.state == "turn"                       # the paper's answer: turn around (5.4)
        return
    assert r.state == "asking"
    req = _landmark_reply(h, 18)                       # asked without 18: the map still has nothing else
    assert 18 in req.skip and req.blocked
    assert r.state == "turn" and r.diverting == 1      # then turn around, as the paper does
    r.state = "navigate"
    r.ask(h.ctx, failed=True, blocked=True)
    _landmark_reply(h, 18)
    _landmark_reply(h, 23)                             # asked without 18: another landmark
    assert r.current == LandmarkTarget(code=23) and r.diverting == 2


def test_rescuer_stops_and_scans_when_the_target_is_lost():
    r = Rescuer({"target": 7, "lost_hold_s": 0.3})
    h = Harness(r)
    r.state, r.current = "navigate", LandmarkTarget(code=7)
    for _ in range(5):
        h.deliver("target_tracker/tracking", "target_tracker", _status(LandmarkTarget(code=7), 0.8))
        h.tick()
        h.advance(0.1)
    assert r.state == "scan"
    h.tick()
    assert any(b.action.kind == "stop" for b in h.take("nav_bid"))
    # found again during the scan: back to navigating, same target
    h.deliver("target_tracker/tracking", "target_tracker", _status(LandmarkTarget(code=7), 0.0))
    h.tick()
    assert r.state == "navigate" and r.current == LandmarkTarget(code=7)


def test_a_target_found_and_lost_again_after_two_scans_is_given_up_on():
    r = Rescuer({"target": 7, "lost_hold_s": 0.3})
    h = Harness(r)
    r.state, r.current = "navigate", LandmarkTarget(code=7)

    def lose_then_find():
        for _ in range(5):
            h.deliver("target_tracker/tracking", "target_tracker", _status(LandmarkTarget(code=7), 0.8))
            h.tick()
            h.advance(0.1)
        if r.state == "scan":  # the scan finds it: navigating again
            h.deliver("target_tracker/tracking", "target_tracker", _status(LandmarkTarget(code=7), 0.0))
            h.tick()
            assert r.state == "navigate"
            return "scan"
        return r.state

    h.take("map_request")
    assert lose_then_find() == "scan"
    assert lose_then_find() == "scan"
    assert h.take("map_request") == []
    # lost a third time within the window: a diverting target, not a third scan
    assert lose_then_find() == "asking"
    req = h.take("map_request")[-1]
    assert req.kind == "diverting_target" and req.target == 7
    # a new target starts the count again
    r.announce(h.ctx, LandmarkTarget(code=3))
    r.state = "navigate"
    assert r.lost_scan_times == []


def _lost_near(r, h, d, heading, tilt=None):
    """The goal's status: lost (imprecision 0.8), believed ``d`` m away at ``heading``."""
    st = TargetStatus(stamp=0, sender="target_tracker", target=LandmarkTarget(code=7), imprecision=0.8,
                      heading=heading, distance=Fuzzy.around(d, 0.3).to_msg(), tilt=tilt)
    for _ in range(5):
        h.deliver("target_tracker/tracking", "target_tracker", st)
        h.tick()
        h.advance(0.1)
    return st


def test_a_target_lost_too_close_to_frame_is_backed_off_from_then_looked_at():
    from services.core.robot import frame_distance

    r = Rescuer({"target": 7, "lost_hold_s": 0.3, "label_scales": {"7": 2.0}})
    h = Harness(r)
    r.state, r.current = "navigate", LandmarkTarget(code=7)
    st = _lost_near(r, h, 0.8, 0.5, tilt=0.6)
    assert r.state == "reframe"
    # a base that does what the motion bids say: turns in place beyond 35 degrees, else drives and steers
    x = y = yaw = 0.0
    tx, ty = 0.8 * math.cos(0.5), 0.8 * math.sin(0.5)
    for _ in range(600):
        if r.state != "reframe":
            break
        h.deliver("target_tracker/tracking", "target_tracker", st)
        h.tick()
        moves = [b.action for b in h.take("nav_bid") if b.resource == "motion"]
        if r.state != "reframe":
            break  # turned back: the scan starts
        assert moves and all(m.kind == "move" for m in moves)
        m = moves[-1]
        if abs(m.direction) > math.radians(35):
            step, turn = 0.0, math.copysign(0.1, m.direction)
        else:
            step, turn = 0.05 * m.speed, 0.5 * m.direction
        h.deliver("base/odom", "base", odom(dx=step, dyaw=turn))
        x, y, yaw = x + step * math.cos(yaw), y + step * math.sin(yaw), wrap_atan2(yaw + turn)
        h.advance(0.1)
    assert r.state == "scan" and r.scan_reason == "lost"
    need = frame_distance(2.0, math.radians(r.p.reframe_margin_deg))
    assert math.hypot(x - tx, y - ty) >= need  # far enough out for a look to frame the label
    facing = abs(wrap_atan2(math.atan2(ty - y, tx - x) - yaw))
    assert facing <= math.radians(r.p.turn_tolerance_deg) + 0.1  # and facing where it is believed to be
    # the scan looks that way first, at the label's own tilt
    pan, tilt = r.scan_first[0]
    assert abs(pan) <= r.p.turn_tolerance_deg + 6 and tilt == pytest.approx(math.degrees(0.6), abs=0.1)
    assert r.reframes == 1


@pytest.mark.parametrize("scale,d,params", [(1.0, 0.9, {}), (2.0, 1.6, {}), (2.0, 0.8, {"reframe": False})])
def test_a_target_lost_where_its_label_can_be_framed_is_scanned_for_at_once(scale, d, params):
    r = Rescuer({"target": 7, "lost_hold_s": 0.3, "label_scales": {"7": scale}, **params})
    h = Harness(r)
    r.state, r.current = "navigate", LandmarkTarget(code=7)
    _lost_near(r, h, d, 0.5)
    assert r.state == "scan" and r.reframes == 0


def test_turning_around_again_and_again_moves_farther_each_time():
    r = Rescuer({"target": 7, "search_growth": 2.0})
    h = Harness(r)
    got = []
    for _ in range(4):
        r.on_diverting(h.ctx, DivertingTarget(kind="none", reason="nothing in sight"))
        assert r.state == "turn"
        got.append(r.direction_s)
    assert got == [3.0, 6.0, 12.0, 12.0]  # doubling, up to search_max_s
    # the map has somewhere to go: the next search starts small again
    r.on_diverting(h.ctx, DivertingTarget(kind="landmark", code=4))
    r.on_diverting(h.ctx, DivertingTarget(kind="none", reason="nothing in sight"))
    assert r.direction_s == 3.0
    # the paper's search: always the same, always turning about
    r = Rescuer({"target": 7, "search_growth": 1.0, "search_turn_deg": 180, "turn_around_spread_deg": 0})
    h = Harness(r)
    for _ in range(3):
        yaw = r.yaw
        r.on_diverting(h.ctx, DivertingTarget(kind="none", reason="nothing in sight"))
        assert r.direction_s == 3.0 and abs(wrap_atan2(r.turn_goal - yaw)) == pytest.approx(math.pi)


def test_the_default_search_is_a_widening_spiral():
    r = Rescuer({"target": 7, "turn_around_spread_deg": 0})
    h = Harness(r)
    turns, legs = [], []
    for _ in range(4):
        yaw = r.yaw
        r.on_diverting(h.ctx, DivertingTarget(kind="none", reason="nothing in sight"))
        turns.append(round(math.degrees(wrap_atan2(r.turn_goal - yaw))))
        legs.append(r.direction_s)
        r.yaw = r.turn_goal  # the turn done
    assert abs(turns[0]) == 180 and turns[1:] == [90, 90, 90]  # about first, then always left: a spiral
    assert legs == [3.0, 4.5, 6.75, 10.125]


def test_map_manager_answers_requests_as_topics_and_as_queries():
    from schemas import keys
    from schemas.messages import MapReply, MapRequest, MapSnapshot
    from services.map_manager.service import MapManager

    mm = MapManager()
    bus = LocalBus()
    node = Node(mm, bus, clock="realtime")
    node.open()
    view = tuple(sighting(c, d, h) for c, d, h in [(1, 2.0, 0.6), (2, 2.5, -0.4), (3, 3.5, 0.2), (4, 1.5, -1.2)])
    bus.publish(keys.key("r1", "vision", "sightings"),
                Sightings(stamp=node.ctx.now, sender="vision", sightings=view).model_dump_json().encode())
    node.ctx.now = __import__("time").time()
    mm.on_tick(node.ctx)
    req = MapRequest(stamp=0, sender="risk_manager", request_id=5, kind="quality", codes=(1, 2, 3, 4))
    out = bus.query(keys.query_key("r1", "map_manager", "map_request"), req.model_dump_json().encode())
    rep = MapReply.model_validate_json(out[0])
    assert rep.request_id == 5 and rep.requester == "risk_manager" and 0.0 < rep.quality <= 1.0
    snap = MapSnapshot.model_validate_json(bus.query(keys.query_key("r1", "map_manager", "snapshot"))[0])
    assert len(snap.regions) >= 2 and set(snap.located) == {1, 2, 3, 4} and snap.beta_units
    # a malformed query is refused and counted, not answered
    assert bus.query(keys.query_key("r1", "map_manager", "map_request"), b"{}") == []
    assert node.rejects == 1


def _reply(req, dt):
    return MapReply(stamp=0, sender="map_manager", request_id=req.request_id, requester="rescuer",
                    kind="diverting_target", diverting=dt)


def test_bump_on_a_map_edge_is_judged_when_it_happens():
    from services.pilot.avoid import EdgeEvidence, edge_of_bump

    lms = {3: (1.0, -1.0), 4: (1.0, 1.0), 5: (3.0, 0.0)}
    edges = {frozenset((3, 4)), frozenset((4, 5)), frozenset((3, 5))}
    edge, s = edge_of_bump((1.05, 0.2), lms, edges, tol=0.3)
    assert edge == (3, 4) and s == pytest.approx(1.2)
    assert edge_of_bump((0.2, 0.0), lms, edges, tol=0.3) is None          # near no edge
    assert edge_of_bump((1.0, -0.95), lms, edges, tol=0.3) is None        # the landmark's own box
    ev = EdgeEvidence(min_episodes=2, min_spread=0.35)
    assert not ev.add((3, 4), 1.2, now=0.0)
    assert not ev.add((3, 4), 1.25, now=0.1)      # the same contact, still pressed
    assert not ev.add((3, 4), 1.3, now=5.0)       # a second contact, but at the same spot
    assert ev.add((3, 4), 1.6, now=9.0)           # spread along the edge: a wall
    ev2 = EdgeEvidence(min_episodes=2, min_spread=0.35, memory_s=10.0)
    ev2.add((3, 4), 1.0, now=0.0)
    assert not ev2.add((3, 4), 1.6, now=20.0)     # the first is forgotten


def test_pilot_reports_a_wall_from_two_bumps_along_an_edge():
    p = Pilot()
    h = Harness(p)
    from schemas.messages import MapSnapshot

    h.deliver("map_manager/snapshot", "map_manager", MapSnapshot(
        stamp=0, sender="map_manager", regions=((3, 4, 5),), arcs=(), beta_units=(), blocked=(), located=(3, 4, 5),
        refused=0))
    h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(
        sighting(3, math.hypot(0.3, 1.0), math.atan2(-1.0, 0.3)), sighting(4, math.hypot(0.3, 1.0), math.atan2(1.0, 0.3)),
        sighting(5, 2.0, 0.0))))
    h.deliver("base/bumper", "base", BumperContact(stamp=0, sender="base", side="front", x=0.25, y=-0.25))
    assert h.take("blocked_edge") == []
    h.now = 3.0
    h.deliver("vision/sightings", "vision", Sightings(stamp=3, sender="vision", sightings=(
        sighting(3, math.hypot(0.3, 1.0), math.atan2(-1.0, 0.3)), sighting(4, math.hypot(0.3, 1.0), math.atan2(1.0, 0.3)),
        sighting(5, 2.0, 0.0))))
    h.deliver("base/bumper", "base", BumperContact(stamp=3, sender="base", side="front", x=0.25, y=0.25))
    got = h.take("blocked_edge")
    assert [(b.a, b.b) for b in got] == [(3, 4)]


def _wall_pilot(**params):
    """A Pilot with landmarks 3 and 4 either side ahead and 5 beyond, and a map whose only region is (4, 5, 6):
    the pair (3, 4) is no edge of it."""
    from schemas.messages import MapSnapshot

    p = Pilot(params)
    h = Harness(p)
    h.deliver("map_manager/snapshot", "map_manager", MapSnapshot(
        stamp=0, sender="map_manager", regions=((4, 5, 6),), arcs=(), beta_units=(), blocked=(), located=(4, 5, 6),
        refused=0))
    return p, h


def _bump_between(h, t: float, y: float) -> list:
    h.now = t
    h.deliver("vision/sightings", "vision", Sightings(stamp=t, sender="vision", sightings=(
        sighting(3, math.hypot(0.3, 1.0), math.atan2(-1.0, 0.3)), sighting(4, math.hypot(0.3, 1.0), math.atan2(1.0, 0.3)),
        sighting(5, 3.0, 0.0))))
    h.deliver("base/bumper", "base", BumperContact(stamp=t, sender="base", side="front", x=0.25, y=y))
    return [(b.a, b.b) for b in h.take("blocked_edge")]


def test_pilot_reports_a_wall_between_landmarks_that_are_no_map_edge():
    _, h = _wall_pilot()
    assert _bump_between(h, 0.0, -0.25) == []
    assert _bump_between(h, 3.0, 0.25) == [(3, 4)]       # the Map Manager makes it an edge
    _, h = _wall_pilot(pair_max_len=0)                     # map edges only: not seen
    assert _bump_between(h, 0.0, -0.25) == [] and _bump_between(h, 3.0, 0.25) == []


@pytest.mark.parametrize("pairs,expected", [("nearest", (3, 4)), ("edges", (3, 5))])
def test_a_wall_goes_between_the_landmarks_whose_line_runs_nearest_its_bumps(pairs, expected):
    """A wall 3-4 (x = 0.3) and a map edge 3-5 from one of its ends that
    passes 0.17-0.25 m from its bumps: the wall is 3-4, no edge of the map."""
    from schemas.messages import MapSnapshot

    p = Pilot({"wall_pairs": pairs})
    h = Harness(p)
    h.deliver("map_manager/snapshot", "map_manager", MapSnapshot(
        stamp=0, sender="map_manager", regions=((3, 5, 6),), arcs=(), beta_units=(), blocked=(), located=(3, 5, 6),
        refused=0))
    got = []
    for t, y in ((0.0, -0.3), (3.0, 0.1)):
        h.now = t
        h.deliver("vision/sightings", "vision", Sightings(stamp=t, sender="vision", sightings=tuple(
            sighting(c, math.hypot(x, yy), math.atan2(yy, x)) for c, x, yy in ((3, 0.3, -1.0), (4, 0.3, 1.0),
                                                                            (5, 0.9, 2.0)))))
        h.deliver("base/bumper", "base", BumperContact(stamp=t, sender="base", side="front", x=0.27, y=y))
        got += [(b.a, b.b) for b in h.take("blocked_edge")]
    assert got == [expected]


def test_bumps_on_a_landmark_box_are_no_wall_between_landmarks():
    _, h = _wall_pilot()
    assert _bump_between(h, 0.0, -0.8) == []              # landmark 3's box (at y = -1): not counted
    assert _bump_between(h, 3.0, -0.4) == []              # so one contact on the line, not two 0.4 m apart


def test_rescuer_follows_the_route_and_avoids_what_failed():
    from schemas.messages import BlockedEdge, EdgeTarget

    r = Rescuer({"target": 7})
    h = Harness(r)
    r.state, r.current = "navigate", LandmarkTarget(code=7)
    h.deliver("pilot/blocked_edge", "pilot", BlockedEdge(stamp=0, sender="pilot", a=1, b=2))
    req = h.take("map_request")[-1]
    assert req.avoid == () and req.toward is None   # a reported wall is the map's to know
    h.deliver("map_manager/reply", "map_manager", _reply(req, DivertingTarget(kind="edge", left=3, right=4)))
    assert r.current == EdgeTarget(left=3, right=4)
    # crossed: linear obstacles are known, so the next diverting target is asked for
    h.deliver("target_tracker/tracking", "target_tracker",
                 _status(EdgeTarget(left=3, right=4), 0.1).model_copy(update={"at_target": True}))
    h.tick()
    req = h.take("map_request")[-1]
    assert req.crossed == (3, 4)  # the map is told which edge was crossed, and which way
    # the same edge again (the map has not changed): not taken twice, the goal instead
    h.deliver("map_manager/reply", "map_manager", _reply(req, DivertingTarget(kind="edge", left=3, right=4)))
    assert r.current == LandmarkTarget(code=7) and r.state == "navigate"
    # heading for the goal, the Pilot keeps avoiding: the way towards it is avoided
    h.deliver("target_tracker/tracking", "target_tracker",
                 _status(LandmarkTarget(code=7), 0.1).model_copy(update={"heading": 0.4}))
    r.ask(h.ctx)
    req = h.take("map_request")[-1]
    assert req.toward == pytest.approx(0.4) and req.crossed is None
    h.deliver("map_manager/reply", "map_manager", _reply(req, DivertingTarget(
        kind="edge", left=5, right=6, avoided=((3, 9),))))
    assert r.current == EdgeTarget(left=5, right=6)
    # that edge cannot be crossed either: the next request avoids both
    r.ask(h.ctx)
    req = h.take("map_request")[-1]
    assert set(req.avoid) == {(3, 9), (5, 6)}


def test_map_avoids_failed_edges_and_the_edge_towards_a_failed_heading():
    from services.map_manager.topo import exit_edge

    t = Triangulation.from_triangles(FIG11, FIG11_REGIONS)
    heading_ab = math.atan2(*reversed([(FIG11["A"][i] + FIG11["B"][i]) / 2 for i in range(2)]))
    assert exit_edge(t, heading_ab) == frozenset("AB")
    first = diverting_target(t, "G")
    assert first["kind"] == "edge" and {first["left"], first["right"]} == set("AB")
    got = diverting_target(t, "G", blocked=[frozenset("AB")])
    # the only way on is blocked: out of the map and round, through virtual regions
    assert got["kind"] in ("edge", "direction") and (got["kind"] == "direction" or {got["left"], got["right"]} != set("AB"))


def test_pilot_never_steers_by_its_own_avoidance_decision():
    """With the Navigation system's direction lapsed, the Pilot's own winning
    avoidance bid must not become the direction it keeps avoiding along (it
    would drive the robot on its own through a link cut)."""
    p = Pilot()
    h = Harness(p)
    own = Decision(stamp=0, sender="coordinator", resource="motion", winner="pilot",
                   action=Move(direction=0.5, speed=0.6), value=0.95)
    h.deliver("coordinator/decision", "coordinator", own)
    assert p.desired_direction(0.1) is None
    override = Decision(stamp=0, sender="coordinator", resource="motion", winner="teleop",
                        action=Move(direction=0.3, speed=1.0), value=1.0)
    h.deliver("coordinator/decision", "coordinator", override)
    assert p.desired_direction(0.1) == pytest.approx(0.3)


def test_a_bump_on_a_wall_is_put_on_the_shorter_of_two_collinear_pairs():
    """Landmarks 29, 26 and 3 in a row (as a generated world had them): a bump
    on the wall 29-26 lies on the line 29-3 too, but a wall from 29 to 3 would
    run through 26's box, so the bump is 29-26's."""
    from services.pilot.avoid import edge_of_bump, passes_landmark

    lms = {29: (0.7, 1.19), 26: (2.89, 3.82), 3: (3.94, 5.13)}
    bump = (1.8, 2.45)
    assert passes_landmark(3, 29, lms, 0.3) and not passes_landmark(26, 29, lms, 0.3)
    assert edge_of_bump(bump, lms, [frozenset((3, 29)), frozenset((26, 29))], 0.3)[0] == (26, 29)
    assert edge_of_bump(bump, lms, [frozenset((3, 29))], 0.3) is None  # the map edge alone is not it
    assert linear_obstacles([(1.4, 2.03), (1.8, 2.5), (2.2, 2.98)], lms, tol=0.3, max_gap=0.7, min_points=3) \
        == [(26, 29)]


def test_a_scan_for_a_lost_landmark_looks_where_it_should_be_first_at_each_tilt():
    from schemas.messages import EdgeTarget
    from services.rescuer.states import first_looks

    r = Rescuer({"target": 7, "lost_hold_s": 0.3, "scan_dwell_s": 0.5})
    h = Harness(r)
    r.state, r.current = "navigate", LandmarkTarget(code=7)
    lost = TargetStatus(stamp=0, sender="target_tracker", target=LandmarkTarget(code=7), imprecision=0.9,
                        heading=math.radians(-40))
    for _ in range(5):
        h.deliver("target_tracker/tracking", "target_tracker", lost)
        h.tick()
        h.advance(0.1)
    assert r.state == "scan"
    seq = []
    for _ in range(12):  # three looks of 0.5 s towards -40 degrees at the three tilts, then the paper's scan
        h.tick()
        for b in h.take("nav_bid"):
            if b.resource == "camera":
                look = (round(math.degrees(b.action.pan)), round(math.degrees(b.action.tilt)))
                if not seq or seq[-1] != look:
                    seq.append(look)
        h.advance(0.25)
    assert seq[:5] == [(-40, 0), (-40, 25), (-40, 50), (0, 0), (30, 0)]
    # nothing first for an edge, without a heading, or when turned off; the pan held within the scan's
    edge = TargetStatus(stamp=0, sender="t", target=EdgeTarget(left=1, right=2), imprecision=0.9, heading=0.3)
    none = TargetStatus(stamp=0, sender="t", target=LandmarkTarget(code=7), imprecision=1.0)
    assert first_looks(edge, (0, 25), (0, 30)) == [] and first_looks(none, (0, 25), (0, 30)) == []
    assert first_looks(lost, (), (0, 30)) == []
    behind = TargetStatus(stamp=0, sender="t", target=LandmarkTarget(code=7), imprecision=0.9, heading=math.pi)
    assert first_looks(behind, (10,), (0, 150, -150)) == [(150.0, 10)]


def test_a_lost_high_label_is_looked_for_first_at_the_tilt_the_target_tracker_gives():
    from services.rescuer.states import first_looks

    def lost(tilt_deg):
        return TargetStatus(stamp=0, sender="target_tracker", target=LandmarkTarget(code=7), imprecision=0.9,
                            heading=math.radians(-100), tilt=None if tilt_deg is None else math.radians(tilt_deg))

    # a scale-2 label 0.94 m high from 0.84 m: 25 and 50 degrees each frame only part of it, 36 frames it
    assert first_looks(lost(36), (0, 25, 50), (0, 150, -150)) == [(-100, 36), (-100, 0), (-100, 25), (-100, 50)]
    # a tilt of the list near it already frames it: no extra look; no tilt: the list alone
    assert first_looks(lost(27), (0, 25, 50), (0, 150, -150)) == [(-100, 0), (-100, 25), (-100, 50)]
    assert first_looks(lost(None), (0, 25), (0, 150)) == [(-100, 0), (-100, 25)]
    # the Rescuer's scan starts there
    r = Rescuer({"target": 7, "lost_hold_s": 0.3, "scan_dwell_s": 0.5})
    h = Harness(r)
    r.state, r.current = "navigate", LandmarkTarget(code=7)
    for _ in range(5):
        h.deliver("target_tracker/tracking", "target_tracker", lost(36))
        h.tick()
        h.advance(0.1)
    assert r.state == "scan"
    h.tick()
    (cam,) = [b for b in h.take("nav_bid") if b.resource == "camera"][-1:]
    assert (round(math.degrees(cam.action.pan)), round(math.degrees(cam.action.tilt))) == (-100, 36)


def test_the_target_status_has_no_tilt_for_a_label_never_measured():
    tt = TargetTracker({"target": 7})
    h = Harness(tt)
    h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=(sighting(7, 2.0, 0.1),)))
    h.tick()
    (st,) = h.take("tracking")[-1:]
    assert st.heading is not None and st.tilt is None


def test_rescuer_judges_blocked_over_the_longer_window_once_a_wall_is_known():
    from schemas.messages import BlockedEdge

    off = Rescuer({"target": 7})
    assert off.blocked_window() == off.p.blocked_window_s == 15.0
    r = Rescuer({"target": 7, "blocked_window_wall_s": 25.0})
    h = Harness(r)
    assert r.blocked_window() == 15.0               # no wall yet: the window of a box
    h.deliver("pilot/blocked_edge", "pilot", BlockedEdge(stamp=0, sender="pilot", a=1, b=2))
    assert r.blocked_window() == 25.0
    Harness(off).deliver("pilot/blocked_edge", "pilot", BlockedEdge(stamp=0, sender="pilot", a=1, b=2))
    assert off.blocked_window() == 15.0             # off (None): always blocked_window_s
