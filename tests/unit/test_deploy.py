"""What deploy/ ships, read without running it: the router configurations are
what services/runtime/security.py makes and zenoh accepts them; the systemd
units' command lines, expanded from each side's environment file the way
systemd does, are accepted by ``qnav``; the two sides run every service once,
each with a certificate that deploy/make-certs.sh makes.  The routers
linked over mutual TLS: tests/integration/test_deploy_routers.py; systemd
itself checking the units: tests/system/test_systemd.py."""
from __future__ import annotations

import json
import os
import re

import pytest

from services.launch import registry
from services.runtime import security
from services.runtime.bus import zenoh_config
from tests.support.deploy import SIDES, env_file, expand, target_services, unit_file
from tests.support.paths import DEPLOY, ROOT


@pytest.mark.parametrize("side", SIDES)
def test_shipped_router_config_is_the_generated_one_and_zenoh_accepts_it(side):
    import zenoh

    path = os.path.join(DEPLOY, side, "router.json5")
    assert security.read_config(path) == security.router_config(side), (
        f"{path} is stale: run `uv run python -m services.runtime.security write-configs deploy`")
    conf = zenoh.Config.from_file(path)
    assert json.loads(conf.get_json("access_control/enabled")) is True
    assert json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    assert json.loads(conf.get_json("transport/link/protocols")) == ["tls"]
    # the bus keeps the file's settings (its 3 s lease) and lets options override endpoints
    merged = zenoh_config("router", listen=["tls/127.0.0.1:1"], config_file=path)
    assert json.loads(merged.get_json("transport/link/tx/lease")) == security.ROUTER_LEASE_MS
    assert json.loads(merged.get_json("listen/endpoints")) == ["tls/127.0.0.1:1"]


def test_a_bad_config_file_is_named():
    with pytest.raises(ValueError, match="no such file"):
        zenoh_config("client", config_file="/nonexistent/zenoh.json5")


def test_the_two_sides_run_every_service_once_with_a_certificate_each():
    on, off = target_services("robot"), target_services("offboard")
    assert sorted(on + off) == sorted(registry.DEFAULT_SERVICES)
    with open(os.path.join(DEPLOY, "make-certs.sh")) as f:
        script = f.read()
    defaults = re.search(r"NAMES=\(([^)]*)\)", script.split("if [ ${#NAMES[@]} -eq 0 ]", 1)[1]).group(1).split()
    assert set(on + off) | {"base", "robot-router", "offboard-router"} <= set(defaults)
    # the Coordinator, the Pilot and Vision publish their commands on board, where the robot's router accepts them
    assert set(security.COMMANDS.values()) <= set(on)


@pytest.mark.parametrize("side", SIDES)
def test_unit_command_lines_expanded_from_the_side_env_are_valid_qnav_commands(side, tmp_path):
    from services.cli import build_parser

    env = env_file(os.path.join(DEPLOY, side, "qnav.env"))
    assert env["QNAV_TLS_DIR"] == security.DEPLOY_TLS_DIR
    lines = []
    for unit in ("qnav-router.service", "qnav@.service") + (("qnav-sim.service",) if side == "robot" else ()):
        u = unit_file(os.path.join(DEPLOY, "systemd", unit))
        assert u["EnvironmentFile"] == ["/etc/qnav/qnav.env"]
        (cmd,) = u["ExecStart"]
        for inst in (target_services(side) if unit == "qnav@.service" else [""]):
            argv = expand(cmd, env, inst)
            assert argv[0] == "/opt/qnav/.venv/bin/qnav", argv
            lines.append(argv[1:])
    for argv in lines:
        try:
            a = build_parser().parse_args(argv)
        except SystemExit:
            pytest.fail(f"qnav does not accept {' '.join(argv)}")
        for attr in ("scenario", "zenoh_config"):
            p = getattr(a, attr, None)
            if p and p.startswith("/opt/qnav/"):  # files of the checkout: they must exist in it
                assert os.path.exists(os.path.join(ROOT, p[len("/opt/qnav/"):])), p
    if side == "offboard":
        router = build_parser().parse_args(lines[0])
        assert router.connect == ["tls/robot.local:7447"]
