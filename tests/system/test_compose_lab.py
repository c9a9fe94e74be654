"""docker-compose's `lab` profile: a Dask scheduler and N workers from the
qnav image (``docker-compose --profile lab up --scale worker=N``), a worker
from outside the compose project as deploy/README.md runs one on another
machine (host network, the scheduler's published port), and ``qnav
experiment --cluster`` on them writing the records a local run writes but
for the wall time.

Needs a Docker engine with docker-compose and the image with the lab extra
(``QNAV_EXTRAS=lab deploy/build-image.sh qnav:lab``; $QNAV_LAB_IMAGE names
another); skipped, saying why, where there is none."""
from __future__ import annotations

import json
import os
import socket
import subprocess
import uuid

import pytest

from tests.support.compose import COMPOSE_FILE, compose as _compose, skip_reason as _skip_reason
from tests.support.paths import ROOT
from tests.support.wait import wait_until
from tests.support.records import canonical_records

LAB_IMAGE = os.environ.get("QNAV_LAB_IMAGE", "qnav:lab")
_SKIP = _skip_reason(LAB_IMAGE, "QNAV_EXTRAS=lab deploy/build-image.sh qnav:lab")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]




@pytest.mark.timeout(600)
@pytest.mark.skipif(_SKIP is not None, reason=str(_SKIP))
def test_lab_profile_runs_an_experiment_on_its_workers_and_one_from_outside(tmp_path):
    project = f"qnavlab{uuid.uuid4().hex[:8]}"
    port = _free_port()
    base = [*_compose(), "-p", project, "-f", COMPOSE_FILE]
    env = {**os.environ, "QNAV_LAB_IMAGE": LAB_IMAGE, "QNAV_SCHEDULER_PORT": str(port),
           "QNAV_SCHEDULER_BIND": "0.0.0.0"}  # the outside worker reaches it on the compose network's gateway
    env.pop("COMPOSE_PROFILES", None)  # --profile lab alone: not .env's onboard and offboard
    out = tmp_path / "out"
    out.mkdir()
    outside = f"{project}-outside"
    run = ["docker", "run", "--rm", "-v", f"{out}:/out", LAB_IMAGE, "experiment", "scenarios/class1_single.yaml",
           "--trials", "1", "--max-time", "5", "--plots", "0", "--quiet"]

    def registered() -> int:
        logs = subprocess.run([*base, "logs", "--no-color", "scheduler"], capture_output=True, text=True, env=env,
                              cwd=ROOT).stdout
        return logs.count("Register worker")

    try:
        r = subprocess.run([*base, "--profile", "lab", "up", "-d", "--scale", "worker=2"], capture_output=True,
                           text=True, env=env, cwd=ROOT, timeout=180)
        assert r.returncode == 0, r.stderr[-3000:]
        ps = subprocess.run(["docker", "ps", "--filter", f"label=com.docker.compose.project={project}", "--format",
                             '{{.Label "com.docker.compose.service"}}'], capture_output=True, text=True).stdout.split()
        assert sorted(ps) == ["scheduler", "worker", "worker"], ps  # the lab profile alone, two workers
        wait_until(lambda: registered() >= 2, 180, "the two compose workers registering")
        # a worker as on another machine: the host's network, the scheduler's port as published, an address of
        # this machine's that the scheduler reaches (here the compose network's gateway)
        gw = subprocess.run(["docker", "network", "inspect", f"{project}_default", "-f",
                             "{{(index .IPAM.Config 0).Gateway}}"], capture_output=True, text=True).stdout.strip()
        assert gw, "no gateway on the compose network"
        subprocess.run(["docker", "run", "-d", "--rm", "--name", outside, "--network", "host", LAB_IMAGE, "cluster",
                        "worker", f"tcp://{gw}:{port}", "--host", gw, "--nworkers", "1", "--name", "outside"],
                       check=True, capture_output=True, timeout=60)
        wait_until(lambda: registered() >= 3, 180, "the outside worker registering")

        c = subprocess.run(run[:3] + ["--network", f"{project}_default"] + run[3:]
                           + ["--out", "/out/cluster", "--cluster", "tcp://scheduler:8786"],
                           capture_output=True, text=True, timeout=400)
        assert c.returncode == 0, c.stderr[-3000:]
        loc = subprocess.run(run + ["--out", "/out/local", "--workers", "2"], capture_output=True, text=True,
                             timeout=400)
        assert loc.returncode == 0, loc.stderr[-3000:]
        recs = [json.loads(x) for x in open(out / "cluster" / "trials.jsonl")]
        assert sorted((r["start"], r["trial"]) for r in recs) == [(s, 0) for s in range(4)]
        assert all(r["failure"] != "error" for r in recs), [r.get("error") for r in recs]
        assert canonical_records(out / "cluster" / "trials.jsonl") == canonical_records(out / "local" / "trials.jsonl")
        assert json.load(open(out / "cluster" / "experiment.json"))["cluster"] == "tcp://scheduler:8786"
    finally:
        subprocess.run(["docker", "rm", "-f", outside], capture_output=True, timeout=60)
        subprocess.run([*base, "--profile", "lab", "down", "-v", "--remove-orphans"], capture_output=True,
                       timeout=120, env=env, cwd=ROOT)
        subprocess.run(["docker", "run", "--rm", "-v", f"{out}:/out", "--entrypoint", "chmod", LAB_IMAGE, "-R",
                        "a+rwX", "/out"], capture_output=True, timeout=60)
