"""Teleoperation: a new robot-level bidder overrides every other system without touching them
(through a Coordinator process: tests/integration/test_teleop_over_zenoh.py)."""
from __future__ import annotations

import math

import pytest

from schemas.messages import Bid
from services.coordinator import Coordinator
from services.runtime.bus import LocalBus
from services.runtime.node import Node
from services.teleop import Teleop


def test_commands_parse_and_unknown_ones_are_refused():
    assert Teleop.parse("w") == ("forward", 0.0) and Teleop.parse("  Forward \n") == ("forward", 0.0)
    assert Teleop.parse("a") == ("left", 0.0) and Teleop.parse("d") == ("right", 0.0)
    assert Teleop.parse("s") == ("stop", 0.0) and Teleop.parse("x") == ("release", 0.0)
    assert Teleop.parse("q") == ("quit", 0.0) and Teleop.parse("move -30") == ("move", -30.0)
    assert Teleop.parse("") is None
    for bad in ("jump", "move", "move 200", "move left", "move nan", "w w"):
        with pytest.raises(ValueError):
            Teleop.parse(bad)


def test_teleop_bids_its_commands_every_period_until_released():
    bus = LocalBus()
    t = Teleop()
    node = Node(t, bus, clock="realtime")
    node.open()
    bids: list[Bid] = []
    bus.subscribe("qnav/r1/teleop/bid", lambda k, p, a: bids.append(Bid.model_validate_json(p)))
    t.on_tick(node.ctx)
    assert bids == []  # released at start
    for line, check in [("w", lambda a: a.kind == "move" and a.direction == 0.0),
                        ("a", lambda a: a.direction == pytest.approx(math.pi / 2)),
                        ("d", lambda a: a.direction == pytest.approx(-math.pi / 2)),
                        ("move 30", lambda a: a.direction == pytest.approx(math.radians(30))),
                        ("s", lambda a: a.kind == "stop")]:
        t.submit(line)
        t.on_tick(node.ctx)
        b = bids[-1]
        assert b.bidder == "teleop" and b.resource == "motion" and b.value == 1.0 and check(b.action), (line, b)
    n = len(bids)
    t.on_tick(node.ctx)
    assert len(bids) == n + 1  # holds until released
    t.submit("x")
    t.on_tick(node.ctx)
    assert len(bids) == n + 1
    quit_called = []
    t.on_quit = lambda: quit_called.append(True)
    t.submit("w")
    t.submit("q")
    t.on_tick(node.ctx)
    assert quit_called == [True] and len(bids) == n + 1  # quit wins over a command queued before it


def test_the_coordinator_refuses_teleop_over_its_cap():
    bus = LocalBus()
    c = Coordinator({"caps": {"pilot": 0.95, "teleop": 0.5}})
    node = Node(c, bus, clock="realtime")
    node.open()
    t = Teleop()
    tn = Node(t, bus, clock="realtime")
    tn.open()
    t.submit("w")
    t.on_tick(tn.ctx)
    assert node.rejects_by_reason == {"over_cap": 1}
