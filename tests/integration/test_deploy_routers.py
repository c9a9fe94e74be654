"""The shipped router configurations run: the robot's and the off-board
routers (deploy/*/router.json5) link over mutual TLS and carry a decision
from the robot to the off-board side."""
from __future__ import annotations

import os
import shutil
import time

import pytest

from schemas import keys
from services.launch.supervisor import Supervisor, free_port
from services.runtime.bus import ZenohBus
from tests.support.certs import make_certs
from tests.support.paths import DEPLOY


@pytest.fixture(scope="module")
def tls(tmp_path_factory) -> str:
    if shutil.which("openssl") is None:
        pytest.skip("deploy/make-certs.sh needs openssl")
    return make_certs(str(tmp_path_factory.mktemp("tls")))


@pytest.mark.timeout(90)
def test_the_shipped_routers_link_and_carry_the_robot_decisions(tls):
    sup = Supervisor()
    buses: list[ZenohBus] = []
    try:
        robot_port, off_port = free_port(), free_port()
        robot = sup.start_router(robot_port, name="robot-router", tls_dir=tls, tls_name="robot-router",
                                 args=["--zenoh-config", os.path.join(DEPLOY, "robot", "router.json5")])
        offboard = sup.start_router(off_port, name="offboard-router", tls_dir=tls, tls_name="offboard-router",
                                    connect=[robot],
                                    args=["--zenoh-config", os.path.join(DEPLOY, "offboard", "router.json5")])
        got: list[bytes] = []
        sub = ZenohBus(connect=[offboard], tls_dir=tls, identity="rescuer")
        buses.append(sub)
        sub.subscribe("qnav/r1/coordinator/decision", lambda k, p, a: got.append(p))
        pub = ZenohBus(connect=[robot], tls_dir=tls, identity="coordinator")
        buses.append(pub)
        end = time.monotonic() + 15
        while time.monotonic() < end and not got:
            pub.publish(keys.key("r1", "coordinator", "decision"), b'{"deploy": 1}')
            time.sleep(0.1)
        assert got, "a decision on the robot never reached the off-board side"
        assert sup.poll() == {}
    finally:
        for b in buses:
            b.close()
        sup.stop_all()
