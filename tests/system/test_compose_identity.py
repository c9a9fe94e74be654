"""The compose deployment is secured like deploy/ (issue 14): its routers make
the certificates at start, every link is mutual TLS with the shipped access
control, and an attacker container on the compose network, holding the
operator's certificate from the volume, cannot take the robot over with
teleoperation bids nor raise a cap, while the robot reaches the target.

Needs a Docker engine with docker-compose and the image of
``deploy/build-image.sh`` (skipped, saying why, without them).  The file's
shape is checked without an engine (``docker-compose config``)."""
from __future__ import annotations

import json
import os
import subprocess
import uuid

import pytest

from tests.support.compose import COMPOSE_FILE, IMAGE, compose as _compose, skip_reason as _skip_reason
from tests.support.paths import ROOT


def _tls_volume(v) -> str | None:
    """'ro' or 'rw' for the tls volume at /tls (compose v1 writes strings, v2 mappings), else None."""
    if isinstance(v, str):
        src, _, rest = v.partition(":")
        target, _, mode = rest.partition(":")
        return (mode or "rw") if (src, target) == ("tls", "/tls") else None
    if v.get("source") == "tls" and v.get("target") == "/tls":
        return "ro" if v.get("read_only") else "rw"
    return None


@pytest.mark.skipif(_compose() is None, reason="no docker compose here")
def test_every_compose_link_is_mutual_tls_with_the_shipped_access_control():
    env = {**os.environ, "COMPOSE_PROFILES": "onboard,offboard"}
    out = subprocess.run([*_compose(), "-f", COMPOSE_FILE, "config"], capture_output=True, text=True, env=env,
                         timeout=60, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    import yaml

    services = yaml.safe_load(out.stdout)["services"]
    routers = {"router": "robot", "router-offboard": "offboard"}
    for name, svc in services.items():
        cmd = svc["command"]
        if "lab" in svc.get("profiles", ()):
            # the lab profile's Dask scheduler and workers are not on the Zenoh bus (deploy/README:
            # keep the scheduler on a trusted network); docker-compose 1.29's config lists every profile
            assert cmd[0] == "cluster" and "--connect" not in cmd, (name, cmd)
            continue
        assert svc["environment"]["QNAV_TLS_DIR"] == "/tls", name
        if name in routers:
            assert cmd[:3] == ["router", "--zenoh-config", f"/opt/qnav/deploy/{routers[name]}/router.json5"], cmd
            assert "make-certs.sh" in " ".join(svc["entrypoint"]) and svc["healthcheck"]["test"]
            assert [v for v in svc["volumes"] if _tls_volume(v) == "rw"], (name, svc["volumes"])
            continue
        eps = [cmd[i + 1] for i, w in enumerate(cmd) if w == "--connect"]
        assert eps and all(e.startswith("tls/") for e in eps), (name, cmd)
        assert [_tls_volume(v) for v in svc["volumes"]] == ["ro"], (name, svc["volumes"])
        dep = next(iter(svc["depends_on"]))
        assert svc["depends_on"][dep]["condition"] == "service_healthy", name
    assert [w for w in services["router-offboard"]["command"] if w.startswith("tls/")] == ["tls/router:7447"]


ATTACK = r"""
import collections, json, time
from schemas.messages import Bid, Decision, Move
from services.runtime.bus import ZenohBus
bus = ZenohBus(connect=["tls/router-offboard:7447"], tls_dir="/tls", identity="operator")
motion = []
bus.subscribe("qnav/r1/coordinator/decision",
              lambda k, p, a: motion.append(Decision.model_validate_json(p).winner)
              if json.loads(p)["resource"] == "motion" else None)
end = time.monotonic() + 120
while not [w for w in motion if w] and time.monotonic() < end:  # the robot is driving
    time.sleep(0.1)
n0, sent = len(motion), 0
while len(motion) < n0 + 30 and time.monotonic() < end:
    bid = Bid(stamp=time.time(), sender="teleop", bidder="teleop", resource="motion",
              action=Move(direction=1.0, speed=1.0), value=1.0, ttl=0.5)
    bus.publish("qnav/r1/teleop/bid", bid.model_dump_json().encode())
    sent += 1
    time.sleep(0.1)
during = motion[n0:n0 + 30]
print(json.dumps({"decisions": len(during), "teleop": during.count("teleop"), "sent": sent,
                  "winners": collections.Counter(during)}))
bus.close()
"""


@pytest.mark.timeout(420)
@pytest.mark.skipif(_skip_reason() is not None, reason=str(_skip_reason()))
def test_compose_refuses_an_operator_certificate_steering_as_teleop_and_raising_caps():
    project = f"qnavid{uuid.uuid4().hex[:8]}"
    base = [*_compose(), "-p", project, "-f", COMPOSE_FILE]
    env = {**os.environ, "COMPOSE_PROFILES": "onboard,offboard", "QNAV_IMAGE": IMAGE,
           "QNAV_SCENARIO": "scenarios/class3_landmarks.yaml"}

    def attacker(*argv, entrypoint=None, timeout=180):
        cmd = ["docker", "run", "--rm", "--network", f"{project}_default", "-v", f"{project}_tls:/tls:ro",
               "-e", "QNAV_TLS_DIR=/tls", "-e", "QNAV_TLS_NAME=operator"]
        if entrypoint:
            cmd += ["--entrypoint", entrypoint]
        return subprocess.run([*cmd, IMAGE, *argv], capture_output=True, text=True, timeout=timeout)

    try:
        up = subprocess.run([*base, "up", "-d", "--no-color"], capture_output=True, text=True, timeout=240, env=env,
                            cwd=ROOT)
        assert up.returncode == 0, up.stdout[-3000:] + up.stderr[-3000:]
        att = attacker("-c", ATTACK, entrypoint="python")
        assert att.returncode == 0, att.stderr[-3000:]
        got = json.loads(att.stdout.strip().splitlines()[-1])
        print(f"compose, forged teleop bids from the operator's certificate: {got}")
        assert got["decisions"] == 30 and got["sent"] >= 20 and got["teleop"] == 0, got
        # caps: a new bidder above the Pilot's avoidance, and a cap above 1, refused with the reason
        r = attacker("param", "set", "coordinator", "caps.evil", "0.99", "--connect", "tls/router-offboard:7447")
        assert r.returncode == 1 and "can only be lowered" in r.stderr, (r.stdout, r.stderr)
        r = attacker("param", "set", "coordinator", "caps.teleop", "5", "--connect", "tls/router-offboard:7447")
        assert r.returncode == 1 and "less than or equal to 1" in r.stderr, (r.stdout, r.stderr)
        # and the robot still reaches the target
        sim_id = subprocess.run(["docker", "ps", "-aq", "--filter", f"label=com.docker.compose.project={project}",
                                 "--filter", "label=com.docker.compose.service=sim"], capture_output=True, text=True)
        sim = subprocess.run(["docker", "wait", sim_id.stdout.split()[0]], capture_output=True, text=True, timeout=300)
        logs = subprocess.run([*base, "logs", "--no-color", "sim"], capture_output=True, text=True, env=env, cwd=ROOT)
        recs = [json.loads(line.split("|", 1)[1]) for line in logs.stdout.splitlines()
                if "|" in line and '"reached"' in line]
        assert sim.stdout.strip() == "0" and recs and recs[-1]["reached"] is True, logs.stdout[-3000:]
    finally:
        subprocess.run([*base, "down", "-v", "--remove-orphans"], capture_output=True, timeout=120, env=env, cwd=ROOT)
