"""Parameters: at start (file < environment < flags) and at run time over the bus (qnav param)."""
from __future__ import annotations

import json
import logging
import os
import subprocess
import time

import pytest

from schemas import keys
from schemas.messages import Bid, Move, ParamReply, ParamRequest, ServiceStatus
from services.runtime import params as P
from services.coordinator import Coordinator, CoordinatorParams
from services.runtime.bus import LocalBus, ZenohBus
from services.runtime.host import Host
from services.runtime.lockstep import Conductor
from services.runtime.node import Node
from services.runtime.service import Service
from services.launch.supervisor import Supervisor, qnav_cmd
from services.target_tracker import TargetTracker, TargetTrackerParams
from services.launch.supervisor import free_port, wait_port

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _req(op, service, name, value=None, sender="tester", seq=0):
    return ParamRequest(stamp=0, sender=sender, seq=seq, op=op, service=service, name=name, value=value)


class _Client:
    """Publishes parameter requests on a local bus and collects the replies."""

    def __init__(self, bus, robot="r1", sender="tester"):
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


# ------------------------------------------------------------------ unit: a node on a local bus
def test_get_set_over_a_local_bus_and_caps_take_effect(caplog):
    bus = LocalBus()
    c = Coordinator()
    node = Node(c, bus, clock="realtime")
    node.open()
    cl = _Client(bus)
    r = cl.ask("get", "coordinator", "caps")
    assert r.ok and r.requester == "tester" and r.request_seq == 0 and r.sender == "coordinator"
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
    bus.publish("qnav/r1/tester/param", b'{"stamp": 0, "sender": "tester", "op": "delete"}')
    assert node.rejects == 1


class _Tuner(Service):
    """Sets the Coordinator's teleop cap at tick 3 of a lockstep run."""
    name = "tuner"
    outputs = ("param",)

    def on_tick(self, ctx):
        if ctx.tick == 3:
            ctx.publish("param", ParamRequest, op="set", service="coordinator", name="caps.teleop", value=0.25)


def test_a_set_during_a_lockstep_run_applies_and_does_not_stall_the_clock():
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


# ------------------------------------------------------------------ over Zenoh, a real service process
def _qnav(*args, env=None, timeout=20):
    return subprocess.run(qnav_cmd(*args), capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                          env={**os.environ, **(env or {})})


@pytest.mark.timeout(60)
def test_qnav_param_get_set_over_zenoh_with_a_coordinator_process():
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor(env={"QNAV_COORDINATOR_CAPS": json.dumps({"pilot": 0.95, "communicator": 0.9, "teleop": 1.0,
                                                               "selfish": 0.3})})
    bus = None
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        # environment over the defaults, --set over the environment
        sup.start("coordinator", qnav_cmd("service", "coordinator", "--connect", ep, "--set", "caps.teleop=0.6"))
        out = _qnav("param", "get", "coordinator", "*", "--connect", ep, "--timeout", "15")
        assert out.returncode == 0, out.stderr
        assert json.loads(out.stdout)["caps"] == {"pilot": 0.95, "communicator": 0.9, "teleop": 0.6, "selfish": 0.3}
        out = _qnav("param", "set", "coordinator", "caps.teleop", "0.4", "--connect", ep)
        assert out.returncode == 0 and out.stdout.strip() == "coordinator.caps.teleop = 0.4", (out.stdout, out.stderr)
        out = _qnav("param", "get", "coordinator", "caps.teleop", "--connect", ep)
        assert out.returncode == 0 and out.stdout.strip() == "0.4"
        # a bad value is refused, named, and changes nothing
        out = _qnav("param", "set", "coordinator", "caps.teleop", "high", "--connect", ep)
        assert out.returncode == 1 and "caps.teleop" in out.stderr and "valid number" in out.stderr, out.stderr
        out = _qnav("param", "get", "coordinator", "caps.teleop", "--connect", ep, "--json")
        rep = ParamReply.model_validate_json(out.stdout.strip())
        assert rep.ok and rep.value == 0.4
        # the new cap took effect in the arbiter: a teleop bid of 0.5 is now refused as over_cap
        bus = ZenohBus(connect=[ep])
        status: list[ServiceStatus] = []
        bus.subscribe("qnav/r1/coordinator/status", lambda k, p, a: status.append(ServiceStatus.model_validate_json(p)))
        time.sleep(0.3)
        bus.publish(keys.key("r1", "teleop", "bid"), _bid("teleop", 0.5).model_dump_json().encode())
        end = time.monotonic() + 5
        while time.monotonic() < end and not (status and status[-1].rejects_by_reason.get("over_cap")):
            time.sleep(0.05)
        assert status and status[-1].rejects_by_reason == {"over_cap": 1}
        # no such service: a clear error, non-zero
        out = _qnav("param", "get", "nosuch", "x", "--connect", ep, "--timeout", "1")
        assert out.returncode == 3 and "no service 'nosuch'" in out.stderr
        assert sup.poll() == {}
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()


@pytest.mark.timeout(30)
def test_qnav_service_refuses_a_bad_start_parameter():
    out = _qnav("service", "coordinator", "--set", "caps=5", "--connect", "tcp/127.0.0.1:1")
    assert out.returncode != 0 and "caps" in out.stderr and "dictionary" in out.stderr
    out = _qnav("service", "target_tracker", "--connect", "tcp/127.0.0.1:1", env={"QNAV_TARGET_TRACKER_PHII": "1"})
    assert out.returncode != 0 and "QNAV_TARGET_TRACKER_PHII" in out.stderr
