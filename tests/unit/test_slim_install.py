"""A robot's install has no extras (pyproject: viz = rerun-sdk, lab =
matplotlib, cma, dask and distributed): every service, the simulator, the launcher and the
live tools must load without them; only the tools that need one import it,
when they run."""
from __future__ import annotations

import subprocess
import sys
import tomllib

from tests.support.paths import ROOT

EXTRAS = ("rerun", "matplotlib", "cma", "pyarrow", "foxglove", "dask", "distributed")

PROBE = f"""
import sys
from services.launch import registry
for name in registry.SERVICES:
    registry.load(name)
import services.cli, services.launch.up, services.launch.trial, services.launch.spare, services.launch.board
import services.tools.live, services.tools.param, services.tools.recorder, services.tools.rerun_bridge
import services.tools.foxglove_bridge
import sim.driver, sim.referee
services.cli.build_parser()
print(sorted(m for m in {EXTRAS!r} if m in sys.modules))
"""


def test_services_launcher_and_tools_load_without_the_extras():
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, cwd=ROOT, timeout=60)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]", f"imported at load time: {out.stdout}"


def test_the_extras_are_optional_and_the_dev_group_installs_them():
    with open(f"{ROOT}/pyproject.toml", "rb") as f:
        pp = tomllib.load(f)
    core = " ".join(pp["project"]["dependencies"])
    for pkg in ("rerun-sdk", "matplotlib", "cma", "dask", "distributed"):
        assert pkg not in core
    extras = pp["project"]["optional-dependencies"]
    assert any(d.startswith("rerun-sdk") for d in extras["viz"])
    assert {d.split(">")[0] for d in extras["lab"]} == {"matplotlib", "cma", "dask", "distributed"}
    assert "qnav[viz,lab]" in pp["dependency-groups"]["dev"]  # uv run (the README's commands) gets them
