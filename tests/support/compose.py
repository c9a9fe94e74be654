"""docker compose for the system tests: the command, the image, and why a test must skip."""
from __future__ import annotations

import os
import shutil
import subprocess

from tests.support.paths import ROOT

IMAGE = os.environ.get("QNAV_IMAGE", "qnav:latest")
COMPOSE_FILE = os.path.join(ROOT, "docker-compose.yml")


def compose() -> list[str] | None:
    """The compose command here (docker-compose 1.x, else the docker plugin), or None."""
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    if shutil.which("docker") and subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    return None


def skip_reason(image: str = IMAGE, build: str = "deploy/build-image.sh") -> str | None:
    """Why a compose run of ``image`` cannot happen here (None: it can)."""
    if compose() is None:
        return "no docker compose here"
    if subprocess.run(["docker", "info"], capture_output=True).returncode != 0:
        return "no Docker engine answers"
    if subprocess.run(["docker", "image", "inspect", image], capture_output=True).returncode != 0:
        return f"no {image} image: build it with {build}"
    return None
