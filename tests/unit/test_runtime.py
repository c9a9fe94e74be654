"""The runtime: lockstep determinism, validation and the arbiters."""
from __future__ import annotations

import json
import logging
import time

import pytest

from schemas import keys
from schemas.messages import Bid, Decision, Look, MotionCommand, Move
from services.communicator import Communicator
from services.coordinator import Coordinator
from services.runtime.bus import LocalBus
from services.runtime.host import Host
from services.runtime.lockstep import Conductor
from services.runtime.node import Node
from services.runtime.service import Service, service_rng


class Producer(Service):
    name = "pilot"
    outputs = ("cmd_vel",)

    def on_tick(self, ctx):
        ctx.publish("cmd_vel", MotionCommand, v=float(ctx.rng.random()), w=0.0)


class Consumer(Service):
    name = "base"
    inputs = ("pilot/cmd_vel", "*/bid")

    def __init__(self):
        super().__init__()
        self.got = []

    def on_message(self, ctx, topic, sender, msg, payload):
        self.got.append((ctx.tick, topic, sender, round(getattr(msg, "v", -1.0), 6)))


def run_local(services, ticks=6):
    bus = LocalBus()
    nodes = [Node(s, bus, seed=3) for s in services]
    conductor = Conductor(bus, [s.name for s in services], max_ticks=ticks)
    assert Host(bus, nodes, conductor, local=True).run(timeout=10)
    return bus, nodes


def test_lockstep_delivers_previous_tick_in_order():
    c = Consumer()
    run_local([Producer(), c])
    # messages stamped t-1 are consumed at t, one per tick, deterministic values
    assert [g[0] for g in c.got] == [1, 2, 3, 4, 5, 6]
    rng = service_rng(3, "pilot")
    assert [g[3] for g in c.got] == [round(float(rng.random()), 6) for _ in range(6)]


def test_lockstep_is_independent_of_arrival_order():
    # two producers whose messages interleave differently must give the same order
    class P2(Producer):
        name = "teleop"
        outputs = ("bid",)

        def on_tick(self, ctx):
            ctx.publish("bid", Bid, bidder="teleop", resource="motion", action=Move(direction=0.0), value=0.5)

    a, b = Consumer(), Consumer()
    run_local([Producer(), P2(), a])
    run_local([P2(), b, Producer()])
    assert a.got == b.got


def _node_with(service):
    bus = LocalBus()
    node = Node(service, bus, clock="realtime")
    node.open()
    return bus, node


@pytest.mark.parametrize("payload,reason", [
    (b"{not json", "json_invalid"),
    (json.dumps({"stamp": 0, "sender": "pilot", "v": "fast", "w": 0}).encode(), "float_parsing"),
    (b'{"stamp": 0, "sender": "pilot", "v": NaN, "w": 0}', "finite_number"),
    (json.dumps({"stamp": 0, "sender": "pilot", "v": 0.1}).encode(), "missing"),
    (json.dumps({"stamp": 0, "sender": "pilot", "v": 0.1, "w": 0, "boost": 1}).encode(), "extra_forbidden"),
    (json.dumps({"stamp": 0, "sender": "pilot", "v": 99.0, "w": 0}).encode(), "less_than_equal"),
    (json.dumps({"stamp": 0, "sender": "intruder", "v": 0.1, "w": 0}).encode(), "sender_mismatch"),
])
def test_malformed_messages_are_dropped_logged_and_counted(payload, reason, caplog):
    c = Consumer()
    bus, node = _node_with(c)
    with caplog.at_level(logging.WARNING):
        bus.publish(keys.key("r1", "pilot", "cmd_vel"), payload)
    assert c.got == []
    assert node.rejects == 1 and node.rejects_by_reason == {reason: 1}
    line = [r.getMessage() for r in caplog.records if "dropped" in r.getMessage()]
    assert len(line) == 1 and "key=qnav/r1/pilot/cmd_vel" in line[0] and f"reason={reason}" in line[0]
    # the service keeps running: a good message still arrives
    bus.publish(keys.key("r1", "pilot", "cmd_vel"), MotionCommand(stamp=0, sender="pilot", v=0.2, w=0).model_dump_json().encode())
    assert len(c.got) == 1
    assert node.status_fields()["rejects"] == 1


def _bid(bidder, value, resource="motion", ttl=0.5, direction=0.0, stamp=0.0):
    """A bid made at ``stamp`` (it lives ``ttl`` from then)."""
    action = Move(direction=direction) if resource == "motion" else Look(pan=direction)
    return Bid(stamp=stamp, sender=bidder, bidder=bidder, resource=resource, action=action, value=value, ttl=ttl)


def test_bid_outside_unit_interval_is_refused_by_the_schema():
    with pytest.raises(ValueError):
        _bid("pilot", 1.2)
    raw = _bid("pilot", 0.5).model_dump_json().replace('"value":0.5', '"value":1.5').encode()
    c = Coordinator()
    bus, node = _node_with(c)
    bus.publish(keys.key("r1", "pilot", "bid"), raw)
    assert node.rejects_by_reason == {"less_than_equal": 1}


def test_arbiter_refuses_unknown_bidders_and_bids_over_cap(caplog):
    c = Coordinator()
    bus, node = _node_with(c)
    with caplog.at_level(logging.WARNING):
        now = time.time()  # a real-time node: bids made now
        bus.publish(keys.key("r1", "stranger", "bid"), _bid("stranger", 0.3, stamp=now).model_dump_json().encode())
        bus.publish(keys.key("r1", "pilot", "bid"), _bid("pilot", 0.99, stamp=now).model_dump_json().encode())
        bus.publish(keys.key("r1", "pilot", "bid"), _bid("pilot", 0.9, stamp=now).model_dump_json().encode())
    assert node.rejects_by_reason == {"unknown_bidder": 1, "over_cap": 1}
    held, n = c.arbiter.winner(node.ctx.now, "motion")
    assert n == 1 and held.bid.value == 0.9


def test_highest_live_bid_wins_stale_never_wins_ties_deterministic():
    c = Communicator()
    a = c.arbiter
    a.offer(0.0, "target_tracker", _bid("target_tracker", 0.6, ttl=0.5))
    a.offer(0.0, "rescuer", _bid("rescuer", 0.85, ttl=0.2))
    assert a.winner(0.1, "motion")[0].bid.bidder == "rescuer"
    assert a.winner(0.25, "motion")[0].bid.bidder == "target_tracker"  # the rescuer's went stale
    assert a.winner(0.6, "motion") == (None, 0)
    a.offer(1.0, "target_tracker", _bid("target_tracker", 0.5, stamp=1.0))
    a.offer(1.0, "risk_manager", _bid("risk_manager", 0.5, stamp=1.0))
    assert a.winner(1.1, "motion")[0].bid.bidder == "risk_manager"


def test_communicator_forwards_remaining_ttl_and_origin():
    c = Communicator()
    bus, node = _node_with(c)
    out = []
    bus.subscribe("qnav/r1/communicator/bid", lambda k, p, a: out.append(Bid.model_validate_json(p)))
    c.arbiter.offer(0.0, "target_tracker", _bid("target_tracker", 0.6, ttl=0.5))
    node.ctx.now = 0.3
    c.on_tick(node.ctx)
    assert len(out) == 1 and out[0].origin == "target_tracker" and out[0].bidder == "communicator"
    assert out[0].ttl == pytest.approx(0.2)


def test_coordinator_publishes_each_decision_with_winner():
    c = Coordinator()
    bus, node = _node_with(c)
    out = []
    bus.subscribe("qnav/r1/coordinator/decision", lambda k, p, a: out.append(Decision.model_validate_json(p)))
    node.ctx.now = 0.0
    c.arbiter.offer(0.0, "communicator", Bid(stamp=0, sender="communicator", bidder="communicator", resource="motion",
                                             action=Move(direction=0.1), value=0.7, origin="target_tracker"))
    c.arbiter.offer(0.0, "pilot", _bid("pilot", 0.4, resource="camera"))
    c.on_tick(node.ctx)
    by = {d.resource: d for d in out}
    assert by["motion"].winner == "communicator" and by["motion"].origin == "target_tracker"
    assert by["camera"].winner == "pilot" and by["camera"].action.kind == "look"
    node.ctx.now = 1.0
    out.clear()
    c.on_tick(node.ctx)
    assert all(d.winner is None for d in out)


def test_keyexpr_matching():
    m = keys.keyexpr_matches
    assert m("qnav/**", "qnav/r1/vision/sightings")
    assert m("qnav/r1/*/bid", "qnav/r1/pilot/bid")
    assert not m("qnav/r1/*/bid", "qnav/r1/pilot/nav_bid")
    assert not m("qnav/r2/**", "qnav/r1/pilot/bid")
    assert m("qnav/*/vision/**", "qnav/r7/vision/sightings")
