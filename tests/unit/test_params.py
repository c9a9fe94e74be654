"""Parameters: at start (file < environment < flags) and at run time over a local bus
(over Zenoh with a service process: tests/integration/test_params_over_zenoh.py)."""
from __future__ import annotations

import json
import logging
import time

import pytest

from schemas import keys
from schemas.messages import Bid, Move, ParamReply, ParamRequest
from services.runtime import params as P
from services.coordinator import Coordinator, CoordinatorParams
from services.runtime.bus import LocalBus
from services.runtime.host import Host
from services.runtime.lockstep import Conductor
from services.runtime.node import Node
from services.runtime.service import Service
from services.target_tracker import TargetTracker, TargetTrackerParams


def _req(op, service, name, value=None, sender="operator", seq=0):
    return ParamRequest(stamp=0, sender=sender, seq=seq, op=op, service=service, name=name, value=value)


class _Client:
    """Publishes parameter requests on a local bus and collects the replies."""

    def __init__(self, bus, robot="r1", sender="operator"):  # a set needs the operator role
        self.bus, self.robot, self.sender, self.seq = bus, robot, sender, 0
        self.replies: list[ParamReply] = []
        bus.subscribe(f"qnav/{robot}/*/param_reply", lambda k, p, a: self.replies.append(ParamReply.model_validate_json(p)))

    def ask(self, op, service, name, value=None) -> ParamReply | None:
        n = len(self.replies)
        req = _req(op, service, name, value, self.sender, self.seq)
        self.seq += 1
        self.bus.publish(keys.key(self.robot, self.sender, "param"), req.model_dump_json().encode())
        new = self.replies[n:]
        assert len(new) <= 1, new
        return new[0] if new else None


def _bid(bidder, value):
    return Bid(stamp=time.time(), sender=bidder, bidder=bidder, resource="motion", action=Move(direction=0.0),
               value=value)


# ------------------------------------------------------------------ a node on a local bus
def test_get_set_over_a_local_bus_and_caps_take_effect(caplog):
    bus = LocalBus()
    c = Coordinator()
    node = Node(c, bus, clock="realtime")
    node.open()
    cl = _Client(bus)
    r = cl.ask("get", "coordinator", "caps")
    assert r.ok and r.requester == "operator" and r.request_seq == 0 and r.sender == "coordinator"
    assert json.loads(r.value) == {"pilot": 0.95, "communicator": 0.9, "teleop": 1.0}
    assert cl.ask("get", "coordinator", "caps.pilot").value == 0.95
    allp = cl.ask("get", "coordinator", "*")
    assert allp.ok and json.loads(allp.value) == {"caps": {"pilot": 0.95, "communicator": 0.9, "teleop": 1.0}}
    # a teleop bid of 0.8 is accepted, then the cap is lowered at run time and the held bid is dropped
    bus.publish(keys.key("r1", "teleop", "bid"), _bid("teleop", 0.8).model_dump_json().encode())
    assert c.arbiter.winner(node.ctx.now, "motion")[0].bid.bidder == "teleop"
    r = cl.ask("set", "coordinator", "caps.teleop", "0.5")
    assert r.ok and r.value == 0.5 and c.p.caps["teleop"] == 0.5 and c.arbiter.caps["teleop"] == 0.5
    assert c.arbiter.winner(node.ctx.now, "motion") == (None, 0)
    with caplog.at_level(logging.WARNING):
        bus.publish(keys.key("r1", "teleop", "bid"), _bid("teleop", 0.8).model_dump_json().encode())
    assert node.rejects_by_reason == {"over_cap": 1}
    # the whole mapping, as JSON text
    r = cl.ask("set", "coordinator", "caps", json.dumps({"pilot": 0.95, "communicator": 0.9, "teleop": 1.0}))
    assert r.ok and c.arbiter.caps["teleop"] == 1.0


@pytest.mark.parametrize("name,value,words", [
    ("caps.teleop", "fast", ["caps.teleop", "valid number"]),
    ("caps", "[1, 2]", ["caps", "valid dictionary"]),
    ("caps", 0.5, ["caps", "valid dictionary"]),
    ("nope", 1.0, ["unknown parameter 'nope'", "known: caps"]),
    ("*", "{}", ["only be read"]),
])
def test_a_bad_set_is_refused_names_the_parameter_and_changes_nothing(name, value, words):
    bus = LocalBus()
    c = Coordinator()
    node = Node(c, bus, clock="realtime")
    node.open()
    before = (dict(c.p.caps), dict(c.arbiter.caps))
    r = _Client(bus).ask("set", "coordinator", name, value)
    assert r is not None and r.ok is False and r.value is None
    for w in words:
        assert w in r.error, r.error
    assert (dict(c.p.caps), dict(c.arbiter.caps)) == before


def test_typed_parameters_are_validated_by_the_model():
    tt = TargetTracker()
    bus = LocalBus()
    Node(tt, bus, clock="realtime").open()
    cl = _Client(bus)
    assert cl.ask("set", "target_tracker", "kappa1", "0.65").value == 0.65 and tt.p.kappa1 == 0.65
    r = cl.ask("set", "target_tracker", "kappa1", 1.5)  # le=1
    assert not r.ok and "kappa1" in r.error and "less than or equal to 1" in r.error and tt.p.kappa1 == 0.65
    assert cl.ask("set", "target_tracker", "target", "null").ok and tt.p.target is None
    assert cl.ask("set", "target_tracker", "target", 21).value == 21
    assert not cl.ask("set", "target_tracker", "target", -3).ok and tt.p.target == 21
    assert cl.ask("set", "target_tracker", "label_scales.21", 2.0).ok and tt.p.label_scales == {"21": 2.0}
    assert not cl.ask("set", "target_tracker", "kappa1", "NaN").ok and tt.p.kappa1 == 0.65


def test_requests_for_another_service_or_robot_are_not_answered():
    bus = LocalBus()
    c = Coordinator()
    node = Node(c, bus, clock="realtime")
    node.open()
    assert _Client(bus).ask("get", "communicator", "caps") is None
    assert _Client(bus, robot="r2").ask("get", "coordinator", "caps") is None
    # a malformed request is dropped and counted like any bad message
    bus.publish("qnav/r1/operator/param", b'{"stamp": 0, "sender": "operator", "op": "delete"}')
    assert node.rejects == 1


class _Tuner(Service):
    """Sets the Coordinator's teleop cap at tick 3 of a lockstep run."""
    name = "tuner"
    outputs = ("param",)

    def on_tick(self, ctx):
        if ctx.tick == 3:
            ctx.publish("param", ParamRequest, op="set", service="coordinator", name="caps.teleop", value=0.25)


def test_a_set_during_a_lockstep_run_applies_and_does_not_stall_the_clock(monkeypatch):
    monkeypatch.setenv("QNAV_OPERATORS", "operator,teleop,tuner")  # the tuner sets parameters: an operator
    bus = LocalBus()
    c = Coordinator()
    replies = []
    bus.subscribe("qnav/r1/coordinator/param_reply", lambda k, p, a: replies.append(ParamReply.model_validate_json(p)))
    nodes = [Node(c, bus), Node(_Tuner(), bus)]
    conductor = Conductor(bus, ["coordinator", "tuner"], max_ticks=8)
    assert Host(bus, nodes, conductor, local=True).run(timeout=10)
    assert len(replies) == 1 and replies[0].ok and replies[0].requester == "tuner"
    assert c.arbiter.caps["teleop"] == 0.25


# ------------------------------------------------------------------ start parameters
def test_start_precedence_defaults_file_env_flags():
    env = {"QNAV_TARGET_TRACKER_KAPPA1": "0.5", "QNAV_TARGET_TRACKER_ALPHA": "3", "QNAV_PILOT_MAX_SPEED": "9"}
    got = P.merge_start_params("target_tracker", TargetTrackerParams, file={"kappa1": 0.1, "phi": 0.4},
                               environ=env, flags=["alpha=4.5", "label_scales.21=2"])
    assert got == {"kappa1": 0.5, "phi": 0.4, "alpha": 4.5, "label_scales": {"21": 2}}
    tt = P.build(TargetTracker, "target_tracker", got)
    assert (tt.p.kappa1, tt.p.phi, tt.p.alpha, tt.p.beta) == (0.5, 0.4, 4.5, TargetTrackerParams().beta)  # beta: the default
    caps = P.merge_start_params("coordinator", CoordinatorParams, environ={}, flags=["caps.teleop=0.9"])
    assert caps == {"caps": {"pilot": 0.95, "communicator": 0.9, "teleop": 0.9}}


def test_start_parameters_errors_name_the_parameter():
    with pytest.raises(P.ParamError, match="QNAV_TARGET_TRACKER_KAPA1 names no parameter"):
        P.env_params("target_tracker", TargetTrackerParams, {"QNAV_TARGET_TRACKER_KAPA1": "0.5"})
    with pytest.raises(P.ParamError, match="unknown parameter 'kapa1'"):
        P.merge_start_params("target_tracker", TargetTrackerParams, environ={}, flags=["kapa1=0.5"])
    with pytest.raises(P.ParamError, match="expected name=value"):
        P.flag_params(["kappa1"])
    with pytest.raises(P.ParamError, match="bad parameter kappa1: Input should be less than or equal to 1"):
        P.build(TargetTracker, "target_tracker", {"kappa1": 7})
    assert P.parse_value("0.5") == 0.5 and P.parse_value("abc") == "abc" and P.parse_value("NaN") == "NaN"
    assert P.parse_value('{"a": 1}') == {"a": 1} and P.parse_value("true") is True
