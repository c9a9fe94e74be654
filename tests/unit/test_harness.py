"""services/runtime/testing.py: the harness checks what the node checks."""
from __future__ import annotations

import math

import pytest
from pydantic import ValidationError

from schemas.messages import Bid, LandmarkSighting, MapRequest, MapSnapshot, MotionCommand, Move, Sightings
from services.coordinator import Coordinator
from services.core.fuzzy import Fuzzy
from services.map_manager.service import MapManager
from services.runtime.service import Service, service_rng
from services.runtime.testing import Harness


class Echo(Service):
    """Publishes one command per tick and rejects bids above 0.9."""
    name = "pilot"
    inputs = ("*/bid",)
    outputs = ("cmd_vel",)

    def on_message(self, ctx, topic, sender, msg, payload):
        if msg.value > 0.9:
            ctx.reject(f"qnav/{ctx.robot}/{topic}", sender, "too_high")
            return False
        self.last = (topic, sender, msg.value)
        return True

    def on_tick(self, ctx):
        ctx.publish("cmd_vel", MotionCommand, v=0.1, w=0.0)


def _bid(sender, value):
    return Bid(stamp=0, sender=sender, bidder=sender, resource="motion", action=Move(direction=0.0), value=value)


def test_publications_are_built_like_the_node_builds_them():
    h = Harness(Echo(), seed=4)
    h.tick()
    h.advance(0.25)
    h.tick()
    msgs = h.messages("cmd_vel")
    assert [(m.stamp, m.sender, m.seq) for m in msgs] == [(0.0, "pilot", 0), (0.25, "pilot", 1)]
    assert h.last("cmd_vel") is msgs[-1] and h.last("status") is None
    assert h.take("cmd_vel") == msgs and h.take("cmd_vel") == [] and h.messages("cmd_vel") == msgs
    # the service's own generator, from the seed and the name
    assert h.ctx.rng.random() == service_rng(4, "pilot").random()


def test_undeclared_topics_wrong_models_and_invalid_fields_are_refused():
    h = Harness(Echo())
    with pytest.raises(ValueError, match="not among its declared outputs"):
        h.ctx.publish("decision", MotionCommand, v=0.0, w=0.0)
    with pytest.raises(TypeError, match="carries MotionCommand"):
        h.ctx.publish("cmd_vel", Bid, bidder="pilot", resource="motion", action=Move(direction=0.0), value=0.5)
    with pytest.raises(ValidationError):
        h.ctx.publish("cmd_vel", MotionCommand, v=99.0, w=0.0)

    class Bad(Service):
        name = "pilot"
        outputs = ("status",)
    with pytest.raises(ValueError, match="runtime's"):
        Harness(Bad())


def test_delivery_follows_the_inputs_and_the_header():
    h = Harness(Echo())
    assert h.deliver("teleop/bid", "teleop", _bid("teleop", 0.5)) is True
    assert h.service.last == ("teleop/bid", "teleop", 0.5)
    assert h.deliver("teleop/bid", "teleop", _bid("teleop", 0.95)) is False
    assert [(r.reason, r.sender) for r in h.rejects] == [("too_high", "teleop")]
    assert h.deliver("teleop/bid", "teleop", _bid("intruder", 0.5)) is False       # the node checks the sender
    assert h.rejects[-1].reason == "sender_mismatch" and h.service.last[2] == 0.5
    with pytest.raises(ValueError, match="does not subscribe"):
        h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision"))
    with pytest.raises(TypeError, match="carries Bid"):
        h.deliver("teleop/bid", "teleop", Sightings(stamp=0, sender="teleop"))
    with pytest.raises(ValueError, match="no topic"):
        h.deliver("teleop/nothing", "teleop", _bid("teleop", 0.5))


def test_lockstep_clock_moves_by_whole_ticks():
    h = Harness(Echo(), lockstep=True, dt=0.05)
    assert (h.tick_no, h.now) == (0, 0.0)
    h.advance(0.1)
    assert (h.tick_no, h.now) == (2, pytest.approx(0.1))
    h.tick_no = 7
    assert h.now == pytest.approx(0.35)


def test_queries_and_parameters():
    h = Harness(MapManager())
    assert h.query("snapshot") is None                       # no map yet
    view = tuple(LandmarkSighting(code=c, distance=Fuzzy.around(d, 0.05).to_msg(),
                                  heading=Fuzzy.around(a, 0.02).to_msg(), source="vision")
                 for c, d, a in [(1, 2.0, 0.6), (2, 2.5, -0.4), (3, 3.5, 0.2), (4, 1.5, -1.2)])
    h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=view))
    h.tick()
    snap = h.query("snapshot")
    assert isinstance(snap, MapSnapshot) and snap.sender == "map_manager"
    rep = h.query("map_request", MapRequest(stamp=0, sender="risk_manager", request_id=3, kind="quality", codes=(1, 2, 3)))
    assert rep.request_id == 3 and rep.requester == "risk_manager" and 0.0 < rep.quality <= 1.0
    with pytest.raises(ValueError, match="no query"):
        h.query("nothing")
    with pytest.raises(TypeError):
        h.query("snapshot", MapRequest(stamp=0, sender="x", request_id=1, kind="quality"))
    c = Harness(Coordinator())
    assert c.set_param("caps.teleop", 0.5) == "caps"
    assert c.service.arbiter.caps["teleop"] == 0.5            # on_params_changed ran


def test_the_map_managers_metric_route_uses_the_walls_reported_and_the_bumps_remembered():
    from schemas.messages import BlockedEdge, MapReply, ObstaclePoint, Obstacles

    h = Harness(MapManager({"core": {"route_bumps": True}, "label_scales": {"4": 2.0}}))
    # a wall 1-2 across the way to the target 4, its end at 2 nearer the straight way
    view = tuple(LandmarkSighting(code=c, distance=Fuzzy.around(d, 0.02).to_msg(),
                                  heading=Fuzzy.around(a, 0.01).to_msg(), source="vision")
                 for c, d, a in [(1, 3.35, -1.11), (2, 1.70, 0.49), (3, 6.0, 1.2), (4, 4.0, 0.0)])
    h.deliver("vision/sightings", "vision", Sightings(stamp=0, sender="vision", sightings=view))
    h.deliver("pilot/blocked_edge", "pilot", BlockedEdge(stamp=0, sender="pilot", a=1, b=2))
    h.tick()
    ask = MapRequest(stamp=0, sender="rescuer", request_id=1, kind="diverting_target", target=4)
    rep = h.query("map_request", ask)
    assert isinstance(rep, MapReply) and rep.diverting.kind == "direction" and rep.diverting.heading > 0.49
    # bumps remembered beyond 2 (a wall the map does not know): round 1 instead
    pts = tuple(ObstaclePoint(x=Fuzzy.around(1.5, 0.05).to_msg(), y=Fuzzy.around(1.3 + 0.4 * i, 0.05).to_msg())
                for i in range(8))
    h.deliver("visual_memory/obstacles", "visual_memory", Obstacles(stamp=0, sender="visual_memory", points=pts))
    h.tick()
    assert len(h.service.core.bumps) == 8
    assert h.query("map_request", ask).diverting.heading < 0


def test_the_metric_route_can_go_round_bumps_only_after_the_way_was_blocked():
    from schemas.messages import BlockedEdge, ObstaclePoint, Obstacles

    h = Harness(MapManager({"core": {"route_bumps": "blocked", "bump_walls": False}, "label_scales": {"4": 2.0}}))
    view = tuple(LandmarkSighting(code=c, distance=Fuzzy.around(d, 0.02).to_msg(),
                                  heading=Fuzzy.around(a, 0.01).to_msg(), source="vision")
                 for c, d, a in [(1, 3.35, -1.11), (2, 1.70, 0.49), (3, 6.0, 1.2), (4, 4.0, 0.0)])
    pts = tuple(ObstaclePoint(x=Fuzzy.around(1.5, 0.05).to_msg(), y=Fuzzy.around(1.3 + 0.4 * i, 0.05).to_msg())
                for i in range(8))
    h.deliver("pilot/blocked_edge", "pilot", BlockedEdge(stamp=0, sender="pilot", a=1, b=2))

    def ask(i, blocked=False):
        # the same view and bumps, fresh
        h.deliver("vision/sightings", "vision", Sightings(stamp=h.now, sender="vision", sightings=view))
        h.deliver("visual_memory/obstacles", "visual_memory",
                  Obstacles(stamp=h.now, sender="visual_memory", points=pts))
        h.tick()
        req = MapRequest(stamp=h.now, sender="rescuer", request_id=i, kind="diverting_target", target=4,
                         blocked=blocked)
        h.deliver("rescuer/map_request", "rescuer", req)
        h.tick()
        return h.take("reply")[-1].diverting

    assert ask(1).heading > 0.49               # the bumps left out: round 2, the nearer end of the known wall
    assert ask(2, blocked=True).heading < 0    # blocked that way: round the bumps too, by 1
    h.advance(30.0)
    assert ask(3).heading < 0                  # ... for route_bumps_hold_s after
    h.advance(31.0)
    assert ask(4).heading > 0.49
    with pytest.raises(ValueError, match="route_bumps"):
        MapManager({"core": {"route_bumps": "sometimes"}})


def test_a_blocked_request_near_a_known_walls_end_with_a_bump_past_it_closes_that_end(caplog):
    import logging

    from schemas.messages import BlockedEdge, ObstaclePoint, Obstacles

    h = Harness(MapManager())
    # the wall 1-2, the robot beside its end at 2, a bump past 2's box (a room wall there), the target 7 beyond
    view = tuple(LandmarkSighting(code=c, distance=Fuzzy.around(math.hypot(x, y), 0.02).to_msg(),
                                  heading=Fuzzy.around(math.atan2(y, x), 0.01).to_msg(), source="vision")
                 for c, x, y in [(1, 0.3, -3.6), (2, 0.3, 0.2), (3, -2.0, 3.0), (7, 2.8, -0.6)])
    pts = (ObstaclePoint(x=Fuzzy.around(0.3, 0.02).to_msg(), y=Fuzzy.around(0.85, 0.02).to_msg()),)
    h.deliver("pilot/blocked_edge", "pilot", BlockedEdge(stamp=0, sender="pilot", a=1, b=2))

    def ask(i, blocked=False):
        h.deliver("vision/sightings", "vision", Sightings(stamp=h.now, sender="vision", sightings=view))
        h.deliver("visual_memory/obstacles", "visual_memory", Obstacles(stamp=h.now, sender="visual_memory", points=pts))
        h.tick()
        h.deliver("rescuer/map_request", "rescuer", MapRequest(stamp=h.now, sender="rescuer", request_id=i,
                                                               kind="diverting_target", target=7, blocked=blocked))
        h.tick()
        return h.take("reply")[-1].diverting

    first = ask(1)
    assert first.kind == "direction" and first.heading > math.atan2(0.2, 0.3)  # round 2, the nearer end
    with caplog.at_level(logging.INFO, logger="qnav.map_manager"):
        second = ask(2, blocked=True)
    assert h.service.core.closed == [(2, 1)]
    assert "blocked at 2's end of the wall 2-1: that end closed" in caplog.text
    assert second.kind == "direction" and second.heading < math.atan2(-3.6, 0.3)  # round 1
    assert ask(3).heading < math.atan2(-3.6, 0.3)  # and so on, asked without a block
