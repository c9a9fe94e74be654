"""The secured link (services/security.py, deploy/make-certs.sh): mutual TLS
keeps out anyone without a certificate of the CA, and the routers' access
control lets only a command's owner publish it (the Coordinator its
decisions), on one router and across the robot/off-board link.

Routers run as `qnav router` processes; the clients are ZenohBus sessions of
this process, each closed on every path.  The access-control rules themselves:
tests/unit/test_security_acl.py."""
from __future__ import annotations

import json
import shutil
import subprocess
import threading
import time

import pytest

from schemas import keys
from schemas.messages import Decision, MotionCommand
from services.runtime import security
from services.runtime.bus import ZenohBus
from services.launch.supervisor import Supervisor, free_port
from tests.support.certs import make_certs
from tests.support.paths import ROOT
from tests.support.wait import wait_until


pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="deploy/make-certs.sh needs openssl")


@pytest.fixture(scope="module")
def tls(tmp_path_factory) -> str:
    return make_certs(str(tmp_path_factory.mktemp("tls")))


@pytest.fixture
def sup():
    s = Supervisor()
    try:
        yield s
    finally:
        s.stop_all()


class Sink:
    """Every sample a subscriber gets, as (key, payload)."""

    def __init__(self) -> None:
        self.got: list[tuple[str, bytes]] = []
        self._lock = threading.Lock()

    def __call__(self, key: str, payload: bytes, att) -> None:
        with self._lock:
            self.got.append((key, payload))

    def payloads(self, key: str) -> list[bytes]:
        with self._lock:
            return [p for k, p in self.got if k == key]


def _decision(sender: str, seq: int = 0) -> bytes:
    return Decision(stamp=time.time(), sender=sender, seq=seq, resource="motion", winner=sender).model_dump_json().encode()


def _publish_until_seen(pub: ZenohBus, key: str, payload: bytes, sink: Sink, timeout: float = 8.0) -> None:
    """Publish until the subscriber gets it (declarations take a moment to travel)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        pub.publish(key, payload)
        time.sleep(0.1)
        if payload in sink.payloads(key):
            return
    raise AssertionError(f"{key} never reached the subscriber")


def _refused(**kw) -> str:
    """Try to open a session; the error text if zenoh refused it."""
    try:
        bus = ZenohBus(**kw)
    except Exception as e:
        return str(e)
    bus.close()
    return ""


@pytest.mark.timeout(90)
def test_without_the_certificate_a_client_cannot_connect(tls, sup, tmp_path):
    ep = sup.start_router(name="robot-router", tls_dir=tls, acl=True)
    port = ep.rsplit(":", 1)[1]
    # the positive control: a client with its certificate connects
    bus = ZenohBus(connect=[ep], tls_dir=tls, identity="coordinator")
    bus.close()

    # a client that trusts the CA but has no certificate of its own
    cfg = tmp_path / "no-cert.json5"
    cfg.write_text(json.dumps({"transport": {"link": {"tls": {"root_ca_certificate": f"{tls}/ca.pem"}}}}))
    assert _refused(connect=[ep], config_file=str(cfg))
    # a certificate with the right name (CN=coordinator) from another CA
    rogue = make_certs(str(tmp_path / "rogue"), "coordinator")
    assert _refused(connect=[ep], tls_dir=rogue, identity="coordinator")
    # plain TCP to the TLS port
    assert _refused(connect=[f"tcp/127.0.0.1:{port}"])
    assert sup.poll() == {}, "the router must survive the refused clients"


@pytest.mark.timeout(90)
def test_only_the_owner_of_a_command_may_publish_it(tls, sup):
    ep = sup.start_router(name="robot-router", tls_dir=tls, acl=True)
    buses: list[ZenohBus] = []
    try:
        def client(name: str) -> ZenohBus:
            b = ZenohBus(connect=[ep], tls_dir=tls, identity=name)
            buses.append(b)
            return b

        listener = client("operator")
        sink = Sink()
        listener.subscribe("qnav/**", sink)
        decision = keys.key("r1", "coordinator", "decision")
        cmd_vel = keys.key("r1", "pilot", "cmd_vel")
        coordinator, pilot, intruder = client("coordinator"), client("pilot"), client("map_manager")

        # the owners' commands arrive
        _publish_until_seen(coordinator, decision, _decision("coordinator"), sink)
        vel = MotionCommand(stamp=time.time(), sender="pilot", seq=0, v=0.2, w=0.0).model_dump_json().encode()
        _publish_until_seen(pilot, cmd_vel, vel, sink)
        # the intruder is connected and may publish on its own topics ...
        snap_req = keys.key("r1", "map_manager", "status")
        _publish_until_seen(intruder, snap_req, b'{"probe": 1}', sink)
        # ... but not the Coordinator's decisions nor the Pilot's velocity commands
        forged = _decision("map_manager")
        forged_vel = MotionCommand(stamp=time.time(), sender="map_manager", seq=0, v=2.0, w=0.0).model_dump_json().encode()
        for _ in range(10):
            intruder.publish(decision, forged)
            intruder.publish(cmd_vel, forged_vel)
            coordinator.publish(cmd_vel, forged_vel)  # the Coordinator does not drive the base itself
            time.sleep(0.05)
        # a session's samples keep their order: once a later allowed one from each forger is through,
        # a forged one that got past the router would have arrived before it
        _publish_until_seen(intruder, snap_req, b'{"probe": 4}', sink)
        _publish_until_seen(coordinator, decision, _decision("coordinator", seq=1), sink)
        assert forged not in sink.payloads(decision)
        assert forged_vel not in sink.payloads(cmd_vel)
        assert sink.payloads(decision) == [p for p in sink.payloads(decision) if b'"coordinator"' in p]
    finally:
        for b in buses:
            b.close()
    assert sup.poll() == {}


@pytest.mark.timeout(120)
def test_nothing_off_board_may_command_the_robot(tls, sup):
    """The robot's router listens; the off-board router connects to it over
    mutual TLS.  Each trusts the other only for the other side's identities:
    the robot's router accepts the off-board agents' messages, but nothing an
    on-board identity publishes off board (a Coordinator certificate used
    off board arrives through the off-board router's link and is refused);
    the off-board router trusts the robot's for the on-board identities, so
    the agents still hear the decisions."""
    robot = sup.start_router(name="robot-router", tls_dir=tls, acl=True, trust=["offboard-router"])
    offboard = sup.start_router(name="offboard-router", tls_dir=tls, acl=True, trust=["robot-router"],
                                connect=[robot])
    buses: list[ZenohBus] = []
    try:
        def client(ep: str, name: str) -> ZenohBus:
            b = ZenohBus(connect=[ep], tls_dir=tls, identity=name)
            buses.append(b)
            return b

        on_sink, off_sink = Sink(), Sink()
        client(robot, "pilot").subscribe("qnav/**", on_sink)
        client(offboard, "rescuer").subscribe("qnav/**", off_sink)
        decision = keys.key("r1", "coordinator", "decision")
        coordinator = client(robot, "coordinator")
        # on-board decisions reach the off-board agents, through both routers
        _publish_until_seen(coordinator, decision, _decision("coordinator"), off_sink, timeout=15.0)
        assert on_sink.payloads(decision)
        # off-board topics reach the robot
        target = keys.key("r1", "rescuer", "target")
        off = client(offboard, "rescuer")
        _publish_until_seen(off, target, b'{"probe": 3}', on_sink)
        # a Coordinator certificate off-board: its "decisions" stop at the robot's router
        fake = client(offboard, "coordinator")
        forged = _decision("coordinator", seq=999)
        _publish_until_seen(fake, keys.key("r1", "coordinator", "status"), b'{"probe": 2}', off_sink)
        for _ in range(10):
            fake.publish(decision, forged)
            time.sleep(0.05)
        wait_until(lambda: forged in off_sink.payloads(decision), 8.0, "the forged decision on the off-board side")
        # the off-board router forwards in order on its one link: once a later allowed sample is through to the
        # robot, the robot's router has judged the forged ones
        _publish_until_seen(off, target, b'{"probe": 5}', on_sink)
        assert forged not in on_sink.payloads(decision), "the robot's router must refuse commands from off-board"
        assert b'{"probe": 2}' not in on_sink.payloads(keys.key("r1", "coordinator", "status")), (
            "the robot's router must refuse anything an on-board identity publishes off board")
    finally:
        for b in buses:
            b.close()
    assert sup.poll() == {}


def test_bad_tls_settings_name_what_is_wrong(tls, tmp_path, monkeypatch):
    monkeypatch.delenv("QNAV_TLS_NAME", raising=False)
    with pytest.raises(ValueError, match="nobody/cert.pem is missing"):
        security.tls_config(tls, "nobody")
    with pytest.raises(ValueError, match="not a directory"):
        security.tls_config(str(tmp_path / "none"), "coordinator")
    bad = tmp_path / "bad"
    (bad / "coordinator").mkdir(parents=True)
    (bad / "ca.pem").write_text("not a certificate")
    with pytest.raises(ValueError, match="ca.pem is not a PEM file"):
        security.tls_config(str(bad), "coordinator")
    from services.runtime.bus import zenoh_config

    with pytest.raises(ValueError, match="QNAV_TLS_NAME"):
        zenoh_config("client", connect=["tls/127.0.0.1:7447"], tls_dir=tls)
    # plain tcp/ endpoints need no certificate (QNAV_TLS_DIR set for a local `qnav up`)
    plain = zenoh_config("client", connect=["tcp/127.0.0.1:7447"], tls_dir=tls)
    assert json.loads(plain.get_json("transport/link/tls/enable_mtls")) is None
    r = subprocess.run(["uv", "run", "--no-sync", "qnav", "router", "--acl", "--listen", f"tcp/127.0.0.1:{free_port()}"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode != 0 and "access control needs mutual TLS" in r.stderr
