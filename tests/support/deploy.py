"""Reading what deploy/ ships as systemd reads it: environment files, unit
files, ExecStart= lines expanded, the services each side's qnav.target wants."""
from __future__ import annotations

import os
import re
import shlex

from tests.support.paths import DEPLOY

SIDES = ("robot", "offboard")
UNITS = ("qnav-router.service", "qnav@.service", "qnav-sim.service")


def env_file(path: str) -> dict[str, str]:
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


def unit_file(path: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    with open(path) as f:
        for line in f:
            line = line.strip()
            if line and not line.startswith(("#", "[")):
                k, _, v = line.partition("=")
                out.setdefault(k, []).append(v)
    return out


def expand(cmd: str, env: dict[str, str], instance: str = "") -> list[str]:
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


def target_services(side: str) -> list[str]:
    wants = " ".join(unit_file(os.path.join(DEPLOY, side, "qnav.target"))["Wants"]).split()
    return [w[len("qnav@"):-len(".service")] for w in wants if w.startswith("qnav@")]
