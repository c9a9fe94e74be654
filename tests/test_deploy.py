"""What deploy/ ships works: the router configurations are what
services/security.py makes and zenoh runs them (robot and off-board routers
linked over mutual TLS, a command crossing); the systemd units are valid
and their command lines, expanded from each side's environment file the
way systemd does, are accepted by ``qnav``; the two sides run every service
once, each with a certificate that deploy/make-certs.sh makes."""
from __future__ import annotations

import json
import os
import re
import shlex
import shutil
import subprocess
import time

import pytest

from schemas import keys
from services.launch import registry, security
from services.runtime.bus import ZenohBus, zenoh_config
from services.launch.supervisor import Supervisor, free_port

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEPLOY = os.path.join(ROOT, "deploy")
SIDES = ("robot", "offboard")
UNITS = ("qnav-router.service", "qnav@.service", "qnav-sim.service")


def _env_file(path: str) -> dict[str, str]:
    out = {}
    with open(path) as f:
        for n, line in enumerate(f, 1):
            line = line.strip()
            if not line or line.startswith("#"):
                continue
            k, sep, v = line.partition("=")
            assert sep and re.fullmatch(r"[A-Z_][A-Z0-9_]*", k), f"{path}:{n}: not KEY=VALUE: {line!r}"
            out[k] = v
    return out


def _unit(path: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line and not line.startswith(("#", "[")):
                k, _, v = line.partition("=")
                out.setdefault(k, []).append(v)
    return out


def _expand(cmd: str, env: dict[str, str], instance: str = "") -> list[str]:
    """An ExecStart= line as systemd runs it: ``${VAR}`` is one word, ``$VAR``
    alone splits into words, ``%i`` is the instance."""
    words = []
    for w in shlex.split(cmd.replace("%i", instance)):
        m = re.fullmatch(r"\$([A-Z_][A-Z0-9_]*)", w)
        if m:
            words.extend(env.get(m.group(1), "").split())
            continue
        words.append(re.sub(r"\$\{([A-Z_][A-Z0-9_]*)\}", lambda m: env[m.group(1)], w))
    return words


def _target_services(side: str) -> list[str]:
    wants = " ".join(_unit(os.path.join(DEPLOY, side, "qnav.target"))["Wants"]).split()
    return [w[len("qnav@"):-len(".service")] for w in wants if w.startswith("qnav@")]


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


@pytest.fixture(scope="module")
def tls(tmp_path_factory) -> str:
    if shutil.which("openssl") is None:
        pytest.skip("deploy/make-certs.sh needs openssl")
    d = str(tmp_path_factory.mktemp("tls"))
    subprocess.run(["bash", os.path.join(DEPLOY, "make-certs.sh"), d], check=True, capture_output=True, timeout=60)
    return d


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


def test_the_two_sides_run_every_service_once_with_a_certificate_each():
    on, off = _target_services("robot"), _target_services("offboard")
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

    env = _env_file(os.path.join(DEPLOY, side, "qnav.env"))
    assert env["QNAV_TLS_DIR"] == security.DEPLOY_TLS_DIR
    lines = []
    for unit in ("qnav-router.service", "qnav@.service") + (("qnav-sim.service",) if side == "robot" else ()):
        u = _unit(os.path.join(DEPLOY, "systemd", unit))
        assert u["EnvironmentFile"] == ["/etc/qnav/qnav.env"]
        (cmd,) = u["ExecStart"]
        for inst in (_target_services(side) if unit == "qnav@.service" else [""]):
            argv = _expand(cmd, env, inst)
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


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze here")
@pytest.mark.parametrize("side", SIDES)
def test_systemd_accepts_the_units(side, tmp_path):
    """systemd-analyze verify on a copy whose paths point at this checkout (it checks the executables exist)."""
    venv_qnav = os.path.join(ROOT, ".venv", "bin", "qnav")
    if not os.path.exists(venv_qnav):
        pytest.skip("no .venv/bin/qnav (run uv sync)")
    units = tmp_path / "units"
    units.mkdir()
    env = tmp_path / "qnav.env"
    shutil.copy(os.path.join(DEPLOY, side, "qnav.env"), env)
    for name in (*UNITS, "qnav.target"):
        src = os.path.join(DEPLOY, "systemd" if name != "qnav.target" else side, name)
        with open(src) as f:
            text = f.read()
        text = (text.replace("/opt/qnav", ROOT).replace("/etc/qnav/qnav.env", str(env))
                .replace("User=qnav", "User=root").replace("Group=qnav", "Group=root"))
        (units / name).write_text(text)
    names = ["qnav-router.service", "qnav-sim.service", "qnav.target"] + [
        f"qnav@{s}.service" for s in _target_services(side)]
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", *[f"./{n}" for n in names]], cwd=units,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr
