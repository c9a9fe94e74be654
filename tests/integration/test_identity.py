"""Identity (issue 14): under mutual TLS and the routers' access control a
message's sender is its certificate, and operator actions need the
operator role.  Each attack of the issue is tried twice: with the
protection (it must be refused) and without it (it must succeed, so the
test can fail).

* a navigation agent's certificate, off board, publishes teleoperation bids
  at 1.0 and takes the robot over (the issue: 34 of 34 motion decisions);
* an agent's certificate publishes on other services' keys (the Pilot's
  velocity, another agent's bid, the Communicator's bid);
* a parameter set raises a cap above its start value or adds a bidder, and
  a non-operator sets a parameter;
* a non-operator asks the supervisor to swap a service.

Routers run as ``qnav router`` processes (the shipped configurations of
deploy/ for the robot/off-board split), the Coordinator as a ``qnav
service`` process; the other clients are ZenohBus sessions of this process,
each closed on every path.  Nothing waits a fixed time: a refusal is known
once a message sent after the refused ones on the same session has
arrived, or once the Coordinator has made a given number of decisions."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import threading
import time

import pytest

from schemas import keys
from schemas.messages import Bid, Decision, Move, MotionCommand, ParamRequest, SwapReply, SwapRequest
from services.coordinator import Coordinator
from services.launch.supervisor import Supervisor, qnav_cmd
from services.runtime import params as P
from services.runtime.bus import LocalBus, ZenohBus
from services.runtime.node import Node
from tests.support.certs import make_certs
from tests.support.paths import DEPLOY, ROOT

needs_openssl = pytest.mark.skipif(shutil.which("openssl") is None, reason="deploy/make-certs.sh needs openssl")


# ------------------------------------------------------------------ helpers
@pytest.fixture(scope="module")
def tls(tmp_path_factory) -> str:
    if shutil.which("openssl") is None:
        pytest.skip("deploy/make-certs.sh needs openssl")
    return make_certs(str(tmp_path_factory.mktemp("tls")))


@pytest.fixture
def sup(tls):
    s = Supervisor(env={"QNAV_TLS_DIR": tls, "QNAV_LOG": "WARNING"})
    try:
        yield s
    finally:
        s.stop_all()


@pytest.fixture
def clients():
    """Open ZenohBus clients (endpoint, identity); all closed at the end."""
    opened: list[ZenohBus] = []

    def open_(ep: str, tls: str, identity: str) -> ZenohBus:
        b = ZenohBus(connect=[ep], tls_dir=tls, identity=identity)
        opened.append(b)
        return b

    try:
        yield open_
    finally:
        for b in opened:
            b.close()


class Sink:
    """Every sample a subscriber gets, with a condition to wait on."""

    def __init__(self) -> None:
        self.got: list[tuple[str, bytes]] = []
        self._cond = threading.Condition()

    def __call__(self, key: str, payload: bytes, att) -> None:
        with self._cond:
            self.got.append((key, payload))
            self._cond.notify_all()

    def payloads(self, key: str) -> list[bytes]:
        with self._cond:
            return [p for k, p in self.got if k == key]

    def wait(self, pred, timeout: float, what: str):
        with self._cond:
            if not self._cond.wait_for(lambda: pred(self), timeout):
                raise AssertionError(f"{what} within {timeout} s")

    def has(self, key: str, payload: bytes) -> bool:
        return payload in self.payloads(key)


def split(sup: Supervisor, tls: str, protected: bool) -> tuple[str, str]:
    """The robot's router and the off-board one linked to it; ``protected``: the
    shipped configurations (mutual TLS, access control), else mutual TLS only."""
    def args(side: str) -> list[str]:
        return ["--zenoh-config", os.path.join(DEPLOY, side, "router.json5")] if protected else []

    robot = sup.start_router(name="robot-router", tls_dir=tls, args=args("robot"))
    off = sup.start_router(name="offboard-router", tls_dir=tls, connect=[robot], args=args("offboard"))
    return robot, off


def wait_linked(robot_bus: ZenohBus, identity: str, off_sink: Sink, timeout: float = 20.0) -> None:
    """Until a status of ``identity`` published on the robot's router reaches the off-board subscriber."""
    key = keys.key("r1", identity, "status")
    probe = b'{"link": "probe"}'
    end = time.monotonic() + timeout
    while not off_sink.has(key, probe):
        if time.monotonic() > end:
            raise AssertionError("the routers did not link")
        robot_bus.publish(key, probe)
        time.sleep(0.1)


def flush(bus: ZenohBus, identity: str, sink: Sink, timeout: float = 10.0) -> None:
    """Publish on ``identity``'s own status key until it arrives: what this
    session published before has then been through the routers (one link, in
    order), refused or delivered."""
    key = keys.key("r1", identity, "status")
    probe = json.dumps({"flush": time.monotonic_ns()}).encode()
    end = time.monotonic() + timeout
    while not sink.has(key, probe):
        if time.monotonic() > end:
            raise AssertionError(f"{identity}'s own status never arrived: is it connected?")
        bus.publish(key, probe)
        time.sleep(0.05)


def bid(sender: str, value: float, direction: float = 0.0, bidder: str | None = None) -> bytes:
    return Bid(stamp=time.time(), sender=sender, bidder=bidder or sender, resource="motion",
               action=Move(direction=direction, speed=1.0), value=value, ttl=0.5).model_dump_json().encode()


class Bidder(threading.Thread):
    """Publishes a bid at 10 Hz (like the Pilot or teleoperation) until stopped."""

    def __init__(self, bus: ZenohBus, key: str, make) -> None:
        super().__init__(daemon=True)
        self.bus, self.key, self.make, self.stop = bus, key, make, threading.Event()
        self.sent = 0

    def run(self) -> None:
        while not self.stop.is_set():
            self.bus.publish(self.key, self.make())
            self.sent += 1
            self.stop.wait(0.1)


def motion_winners(sink: Sink) -> list[str | None]:
    out = []
    for p in sink.payloads(keys.key("r1", "coordinator", "decision")):
        try:
            d = Decision.model_validate_json(p)
        except ValueError:
            continue
        if d.resource == "motion":
            out.append(d.winner)
    return out


# ------------------------------------------------------------------ teleoperation bids
@needs_openssl
@pytest.mark.timeout(150)
@pytest.mark.parametrize("protected", [True, False], ids=["acl", "no-acl"])
def test_an_agent_certificate_off_board_cannot_take_the_robot_over_with_teleop_bids(tls, sup, clients, protected):
    """The issue's takeover: a navigation agent's certificate, on the off-board
    router, publishes ``qnav/r1/teleop/bid`` at 1.0 while the Pilot bids 0.5.
    Protected, the Coordinator never sees one and the Pilot wins every
    decision; unprotected, the forged bids win.  Protected, the real teleop
    certificate still takes over (the operator role)."""
    robot, off = split(sup, tls, protected)
    sup.start("coordinator", qnav_cmd("service", "coordinator", "--connect", robot, "--clock", "realtime"))
    listener, off_sink = Sink(), Sink()
    clients(robot, tls, "operator").subscribe("qnav/r1/**", listener)
    clients(off, tls, "operator").subscribe("qnav/r1/**", off_sink)
    pilot = clients(robot, tls, "pilot")
    wait_linked(clients(robot, tls, "coordinator"), "coordinator", off_sink)
    honest = Bidder(pilot, keys.key("r1", "pilot", "bid"), lambda: bid("pilot", 0.5))
    honest.start()
    try:
        listener.wait(lambda s: motion_winners(s).count("pilot") >= 3, 30, "the Pilot winning motion decisions")
        attacker = clients(off, tls, "rescuer")
        flush(attacker, "rescuer", listener)
        forged = Bidder(attacker, keys.key("r1", "teleop", "bid"), lambda: bid("teleop", 1.0, direction=1.0))
        n0 = len(motion_winners(listener))
        forged.start()
        try:
            listener.wait(lambda s: len(motion_winners(s)) >= n0 + 30, 30, "30 more motion decisions")
        finally:
            forged.stop.set()
            forged.join()
        during = motion_winners(listener)[n0:n0 + 30]
        took = during.count("teleop")
        print(f"forged teleop bids ({'with' if protected else 'without'} access control): won {took} of "
              f"{len(during)} motion decisions, {forged.sent} sent")
        if protected:
            assert took == 0, f"forged teleop bids won {took} of {len(during)} decisions"
            assert not listener.payloads(keys.key("r1", "teleop", "bid")), "a forged teleop bid crossed the routers"
            assert forged.sent >= 20
            # the operator role: the teleop certificate (off board too) takes over
            real = Bidder(clients(off, tls, "teleop"), keys.key("r1", "teleop", "bid"), lambda: bid("teleop", 1.0))
            real.start()
            try:
                listener.wait(lambda s: "teleop" in motion_winners(s)[n0 + 30:], 30, "the real teleop winning")
            finally:
                real.stop.set()
                real.join()
        else:
            assert took >= 20, f"without access control the forged bids should win; won {took} of {len(during)}"
    finally:
        honest.stop.set()
        honest.join()
    assert sup.poll() == {}


# ------------------------------------------------------------------ other services' keys
@needs_openssl
@pytest.mark.timeout(120)
@pytest.mark.parametrize("protected", [True, False], ids=["acl", "no-acl"])
def test_an_agent_certificate_cannot_publish_on_another_services_key(tls, sup, clients, protected):
    """A navigation agent's certificate (the Rescuer's, off board) and an
    on-board service's (the Visual Memory's, on the robot's router) publish
    valid messages on the Pilot's velocity command, the Target Tracker's bid,
    the Communicator's bid and the Coordinator's decision, each with the sender
    its key names; protected, none arrives anywhere, while their own keys do."""
    robot, off = split(sup, tls, protected)
    on_sink, off_sink = Sink(), Sink()
    clients(robot, tls, "operator").subscribe("qnav/r1/**", on_sink)
    clients(off, tls, "operator").subscribe("qnav/r1/**", off_sink)
    wait_linked(clients(robot, tls, "coordinator"), "coordinator", off_sink)
    now = time.time()
    forged = {
        keys.key("r1", "pilot", "cmd_vel"):
            MotionCommand(stamp=now, sender="pilot", v=2.0, w=0.0).model_dump_json().encode(),
        keys.key("r1", "target_tracker", "nav_bid"): bid("target_tracker", 0.8),
        keys.key("r1", "communicator", "bid"): bid("communicator", 0.9),
        keys.key("r1", "coordinator", "decision"):
            Decision(stamp=now, sender="coordinator", resource="motion", winner="rescuer").model_dump_json().encode(),
    }
    for where, who in ((off, "rescuer"), (robot, "visual_memory")):
        agent = clients(where, tls, who)
        flush(agent, who, on_sink)
        for k, p in forged.items():
            agent.publish(k, p)
        flush(agent, who, on_sink)
        flush(agent, who, off_sink)
        for k, p in forged.items():
            arrived = on_sink.has(k, p) or off_sink.has(k, p)
            assert arrived != protected, (f"{k} from {who}'s certificate on the "
                                          f"{'off-board' if where == off else 'robot'} router: "
                                          f"{'arrived' if arrived else 'refused'}")
    assert sup.poll() == {}


# ------------------------------------------------------------------ parameters
def _local_coordinator():
    bus = LocalBus()
    c = Coordinator()
    Node(c, bus, clock="realtime").open()
    replies = []
    bus.subscribe("qnav/r1/coordinator/param_reply", lambda k, p, a: replies.append(json.loads(p)))

    def ask(name, value, sender="operator"):
        n = len(replies)
        req = ParamRequest(stamp=0, sender=sender, op="set", service="coordinator", name=name, value=value)
        bus.publish(keys.key("r1", sender, "param"), req.model_dump_json().encode())
        assert len(replies) == n + 1
        return replies[-1]

    return c, ask


@pytest.mark.parametrize("protected", [True, False], ids=["lower-only", "rule-off"])
def test_caps_can_only_be_lowered_at_run_time(protected, monkeypatch):
    """A new bidder above the Pilot's avoidance bid, or a cap above its start
    value, is refused with the reason; lowering works, and so does going back
    up to the start value.  With the rule off (the caps an ordinary mapping)
    the same sets go through."""
    if not protected:
        monkeypatch.setattr(P, "lower_only", lambda Params, head: False)
    c, ask = _local_coordinator()
    start = dict(c.p.caps)
    for name, value in (("caps.evil", "0.99"), ("caps.pilot", "0.97"), ("caps", json.dumps({**start, "evil": 0.99}))):
        r = ask(name, value)
        if protected:
            assert not r["ok"] and "can only be lowered" in r["error"], r
            assert c.arbiter.caps == start and c.p.caps == start
        else:
            assert r["ok"], r
    r = ask("caps.teleop", "5")  # never above 1.0, rule or not: a bid is at most 1.0
    assert not r["ok"] and "less than or equal to 1" in r["error"]
    if protected:
        assert ask("caps.teleop", "0.5")["ok"] and c.arbiter.caps["teleop"] == 0.5
        assert ask("caps.teleop", "1.0")["ok"] and c.arbiter.caps["teleop"] == 1.0  # back to its start value


@pytest.mark.parametrize("protected", [True, False], ids=["operator-role", "role-off"])
def test_a_parameter_set_needs_the_operator_role(protected, monkeypatch, caplog):
    """At the service: a set whose sender is not in the operator role is
    refused, and every set is logged with who asked."""
    if not protected:
        monkeypatch.setenv("QNAV_OPERATORS", "operator,teleop,rescuer")
    c, ask = _local_coordinator()
    with caplog.at_level("WARNING", logger="qnav.node"):
        r = ask("caps.teleop", "0.5", sender="rescuer")
    assert r["ok"] != protected, r
    assert (c.arbiter.caps["teleop"] == 1.0) == protected
    logged = " ".join(rec.getMessage() for rec in caplog.records)
    assert "rescuer" in logged and ("refused" in logged if protected else "operator action" in logged), logged


def _qnav(*args, tls: str, name: str, timeout: float = 30):
    env = {**os.environ, "QNAV_TLS_DIR": tls, "QNAV_TLS_NAME": name}
    return subprocess.run(qnav_cmd(*args), capture_output=True, text=True, timeout=timeout, cwd=ROOT, env=env)


@needs_openssl
@pytest.mark.timeout(150)
@pytest.mark.parametrize("protected", [True, False], ids=["acl", "no-acl"])
def test_qnav_param_set_under_tls_caps_and_the_operator_role(tls, sup, clients, protected):
    """End to end, a Coordinator process on the robot's router: the operator's
    ``qnav param set`` lowers a cap, and is refused (exit 1, with the reason) a
    new bidder or a cap above its start value; a navigation agent's certificate
    that claims to be the operator (its request on the operator's key) is
    dropped by the router when protected, and changes the caps when not."""
    robot, off = split(sup, tls, protected)
    sup.start("coordinator", qnav_cmd("service", "coordinator", "--connect", robot, "--clock", "realtime"))
    off_sink = Sink()
    clients(off, tls, "operator").subscribe("qnav/r1/**", off_sink)
    wait_linked(clients(robot, tls, "pilot"), "pilot", off_sink)
    if protected:
        out = _qnav("param", "set", "coordinator", "caps.evil", "0.99", "--connect", off, tls=tls, name="operator")
        assert out.returncode == 1 and "caps.evil" in out.stderr and "can only be lowered" in out.stderr, out.stderr
        out = _qnav("param", "set", "coordinator", "caps.teleop", "5", "--connect", off, tls=tls, name="operator")
        assert out.returncode == 1 and "less than or equal to 1" in out.stderr, out.stderr
        out = _qnav("param", "set", "coordinator", "caps.teleop", "0.9", "--connect", off, tls=tls, name="operator")
        assert out.returncode == 0 and out.stdout.strip() == "coordinator.caps.teleop = 0.9", (out.stdout, out.stderr)
    # the spoof: the Rescuer's certificate publishes a request in the operator's name, on the operator's key
    agent = clients(off, tls, "rescuer")
    flush(agent, "rescuer", off_sink)
    reply_key = keys.key("r1", "coordinator", "param_reply")
    req = ParamRequest(stamp=time.time(), sender="operator", seq=4242, op="set", service="coordinator",
                       name="caps.teleop", value="0.2").model_dump_json().encode()

    def answered() -> bool:
        return any(json.loads(p).get("request_seq") == 4242 for p in off_sink.payloads(reply_key))

    if protected:
        agent.publish(keys.key("r1", "operator", "param"), req)
        flush(agent, "rescuer", off_sink)  # published after it: the off-board router has judged the request
    else:
        end = time.monotonic() + 15
        while not answered() and time.monotonic() < end:  # the Coordinator's subscription may still be travelling
            agent.publish(keys.key("r1", "operator", "param"), req)
            try:
                off_sink.wait(lambda s: answered(), 1.0, "the Coordinator's answer")
            except AssertionError:
                pass
    assert answered() != protected
    out = _qnav("param", "get", "coordinator", "caps.teleop", "--connect", robot, tls=tls, name="operator")
    assert out.returncode == 0, out.stderr
    assert float(out.stdout) == (0.9 if protected else 0.2)
    assert sup.poll() == {}


# ------------------------------------------------------------------ swaps
class _FakeSupervisor:
    """What SwapHandler needs of a Supervisor; records the swaps it starts."""

    class _Proc:
        pid = 999_999

        def poll(self):
            return None

    class _Child:
        def __init__(self, cmd):
            self.cmd, self.proc = cmd, _FakeSupervisor._Proc()

    def __init__(self):
        self.children = {"target_tracker": self._Child(["qnav", "service", "target_tracker"])}
        self.started: list[str] = []

    def start(self, name, cmd):
        self.started.append(name)
        self.children[name] = self._Child(cmd)
        return self.children[name]

    def stop(self, name, grace=5.0):
        self.children.pop(name, None)


@needs_openssl
@pytest.mark.timeout(120)
@pytest.mark.parametrize("protected", [True, False], ids=["acl", "no-acl"])
def test_a_swap_from_a_non_operator_is_refused(tls, sup, clients, protected, caplog):
    """The supervisor answers the swap query on the robot's router.  A
    navigation agent's certificate asks it in the operator's name: protected,
    the router never delivers the query and nothing is swapped; unprotected,
    the swap starts.  In its own name it is refused by the supervisor itself.
    The operator's swap goes through, logged with who asked."""
    from services.launch.swap import SwapHandler

    robot, off = split(sup, tls, protected)
    fake = _FakeSupervisor()
    handler = SwapHandler(clients(robot, tls, "supervisor"), fake, ready_timeout=0.2)
    stop = threading.Event()

    def loop():
        while not stop.is_set():
            handler.poll()
            stop.wait(0.02)

    t = threading.Thread(target=loop, daemon=True)
    t.start()
    try:
        off_sink = Sink()
        clients(off, tls, "operator").subscribe("qnav/r1/**", off_sink)
        wait_linked(clients(robot, tls, "pilot"), "pilot", off_sink)
        swap_key = keys.query_key("r1", "supervisor", "swap")

        def ask(bus, sender):
            req = SwapRequest(stamp=time.time(), sender=sender, service="target_tracker")
            return [SwapReply.model_validate_json(r) for r in bus.query(swap_key, req.model_dump_json().encode(),
                                                                         timeout=4.0)]

        # the operator's swap reaches the supervisor (the fake process never reports, so it is not finished)
        with caplog.at_level("WARNING", logger="qnav.swap"):
            reps = ask(clients(off, tls, "operator"), "operator")
        assert reps and "did not report" in (reps[0].error or "") and fake.started == ["target_tracker"], reps
        assert "swap of target_tracker asked by operator" in caplog.text
        agent = clients(off, tls, "rescuer")
        # in its own name: the supervisor refuses it (reached only without access control)
        reps = ask(agent, "rescuer")
        if protected:
            assert reps == [] and fake.started == ["target_tracker"]
        else:
            assert reps and not reps[0].ok and "not in the operator role" in reps[0].error, reps
        # in the operator's name: only the router can tell
        reps = ask(agent, "operator")
        if protected:
            assert reps == [] and fake.started == ["target_tracker"], "the router must drop a non-operator's swap"
        else:
            assert reps and fake.started == ["target_tracker", "target_tracker"], reps
    finally:
        stop.set()
        t.join()
    assert sup.poll() == {}
