"""docker-compose runs the bundled scenario to its end, every service its own
container, as the compose file's header and the README say (docker-compose
1.29): attached ``docker-compose up``, ``docker-compose restart
target_tracker`` from another terminal while the robot drives, an agent that
crashes restarted by its ``restart: on-failure`` policy, the robot still
arriving, and Ctrl-C stopping every container cleanly.

Needs a Docker engine with docker-compose and the image built by
``deploy/build-image.sh`` (it takes minutes and network access to Debian's
archive and PyPI, so the test does not build it: it is skipped, saying why,
where there is no engine or no image)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import uuid

import pytest

from tests.support.compose import COMPOSE_FILE, IMAGE, compose as _compose, skip_reason as _skip_reason
from tests.support.paths import ROOT
from tests.support.wait import wait_until


def _ids(project: str, service: str) -> list[str]:
    out = subprocess.run(["docker", "ps", "-aq", "--filter", f"label=com.docker.compose.project={project}",
                          "--filter", f"label=com.docker.compose.service={service}"], capture_output=True, text=True)
    return out.stdout.split()


@pytest.mark.timeout(420)
@pytest.mark.skipif(_skip_reason() is not None, reason=str(_skip_reason()))
def test_compose_up_survives_a_restart_and_a_crash_and_runs_class1_to_the_target():
    project = f"qnavtest{uuid.uuid4().hex[:8]}"
    base = [*_compose(), "-p", project, "-f", COMPOSE_FILE]
    env = {**os.environ, "COMPOSE_PROFILES": "onboard,offboard", "QNAV_IMAGE": IMAGE}

    def ls() -> dict:
        """`qnav ls` from a container on the compose network, as the operator."""
        r = subprocess.run(["docker", "run", "--rm", "--network", f"{project}_default", "-v", f"{project}_tls:/tls:ro",
                            "-e", "QNAV_TLS_DIR=/tls", "-e", "QNAV_TLS_NAME=operator", IMAGE, "ls", "--connect",
                            "tls/router-offboard:7447", "--json", "--wait", "3"], capture_output=True, text=True,
                           timeout=60)
        return json.loads(r.stdout or "{}") if r.returncode == 0 else {}

    up = subprocess.Popen([*base, "up", "--no-color"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                          env=env, cwd=ROOT, start_new_session=True)
    try:
        # the Target Tracker bids: the robot is under way to the target
        wait_until(lambda: ls().get("r1", {}).get("target_tracker", {}).get("bids", 0) > 0, 240,
                   "the Target Tracker bidding")
        r = subprocess.run([*base, "restart", "target_tracker"], capture_output=True, text=True, env=env, cwd=ROOT,
                           timeout=60)
        assert r.returncode == 0, r.stderr
        # a crash: every process of the Rescuer's container but its init killed; on-failure starts it again
        (rescuer,) = _ids(project, "rescuer")
        subprocess.run(["docker", "exec", rescuer, "sh", "-c", "kill -KILL -1"], capture_output=True, timeout=30)
        wait_until(lambda: subprocess.run(["docker", "inspect", "-f", "{{.RestartCount}}", rescuer],
                                          capture_output=True, text=True).stdout.strip() == "1", 60,
                   "docker restarting the crashed Rescuer")
        (sim,) = _ids(project, "sim")
        rc = subprocess.run(["docker", "wait", sim], capture_output=True, text=True, timeout=300).stdout.strip()
        logs = subprocess.run([*base, "logs", "--no-color", "sim"], capture_output=True, text=True, env=env, cwd=ROOT)
        recs = [json.loads(line.split("|", 1)[1]) for line in logs.stdout.splitlines()
                if "|" in line and '"reached"' in line]
        assert rc == "0" and recs and recs[-1]["reached"] is True, logs.stdout[-3000:]
        assert recs[-1]["mode"] == "zenoh-realtime"
        assert up.poll() is None, "docker-compose up ended with the restart"
        # Ctrl-C: compose stops every container (SIGTERM), each closes its Zenoh session and exits 0
        os.killpg(up.pid, signal.SIGINT)
        out, _ = up.communicate(timeout=120)
        ps = subprocess.run(["docker", "ps", "-a", "--filter", f"label=com.docker.compose.project={project}",
                             "--format", "{{.Names}} {{.Status}}"], capture_output=True, text=True, env=env)
        statuses = [line for line in ps.stdout.splitlines() if line.strip()]
        assert len(statuses) == 12, statuses
        assert all("Exited (0)" in line for line in statuses), (statuses, out[-3000:])
    finally:
        if up.poll() is None:
            os.killpg(up.pid, signal.SIGKILL)
            up.wait()
        subprocess.run([*base, "down", "-v", "--remove-orphans"], capture_output=True, timeout=120, env=env, cwd=ROOT)
