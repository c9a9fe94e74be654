"""docker compose runs the bundled scenario to its end, every service its own container.

Needs a Docker engine with docker-compose and the image built by
``deploy/build-image.sh`` (it takes a few minutes and network access to
Debian's archive and PyPI, so the test does not build it: it is skipped,
saying why, where there is no engine or no image)."""
from __future__ import annotations

import json
import os
import subprocess
import uuid

import pytest

from tests.support.compose import COMPOSE_FILE, IMAGE, compose as _compose, skip_reason as _skip_reason
from tests.support.paths import ROOT


@pytest.mark.timeout(300)
@pytest.mark.skipif(_skip_reason() is not None, reason=str(_skip_reason()))
def test_compose_up_runs_class1_to_the_target_and_everything_stops_cleanly():
    project = f"qnavtest{uuid.uuid4().hex[:8]}"
    base = [*_compose(), "-p", project, "-f", COMPOSE_FILE]
    env = {**os.environ, "COMPOSE_PROFILES": "onboard,offboard", "QNAV_IMAGE": IMAGE}
    try:
        up = subprocess.run([*base, "up", "--no-color", "--exit-code-from", "sim"], capture_output=True, text=True,
                            timeout=240, env=env, cwd=ROOT)
        assert up.returncode == 0, up.stdout[-3000:] + up.stderr[-3000:]
        recs = [json.loads(line.split("|", 1)[1]) for line in up.stdout.splitlines()
                if line.startswith("sim") and "|" in line and '"reached"' in line]
        assert recs and recs[-1]["reached"] is True and recs[-1]["mode"] == "zenoh-realtime"
        # on the way down every container got SIGTERM and closed its Zenoh session: all exited 0
        ps = subprocess.run(["docker", "ps", "-a", "--filter", f"label=com.docker.compose.project={project}",
                             "--format", "{{.Names}} {{.Status}}"], capture_output=True, text=True, env=env)
        statuses = [line for line in ps.stdout.splitlines() if line.strip()]
        assert len(statuses) == 12, statuses
        assert all("Exited (0)" in line for line in statuses), statuses
    finally:
        subprocess.run([*base, "down", "-v", "--remove-orphans"], capture_output=True, timeout=120, env=env, cwd=ROOT)
