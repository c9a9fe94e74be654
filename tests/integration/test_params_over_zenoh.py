"""Parameters over Zenoh: ``qnav param get|set`` against a Coordinator process,
and ``qnav service`` refusing a bad start parameter."""
from __future__ import annotations

import json
import os
import subprocess
import time

import pytest

from schemas import keys
from schemas.messages import Bid, Move, ParamReply, ServiceStatus
from services.launch.supervisor import Supervisor, free_port, qnav_cmd, wait_port
from services.runtime.bus import ZenohBus
from tests.support.paths import ROOT
from tests.support.wait import wait_until


def _bid(bidder, value):
    return Bid(stamp=time.time(), sender=bidder, bidder=bidder, resource="motion", action=Move(direction=0.0),
               value=value)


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
        wait_until(lambda: status, 10, "a status from the coordinator")  # our subscription is in place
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
