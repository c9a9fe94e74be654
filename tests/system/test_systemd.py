"""systemd itself accepts the shipped units (systemd-analyze verify, on a copy
pointing at this checkout); skipped where there is no systemd-analyze."""
from __future__ import annotations

import os
import shutil
import subprocess

import pytest

from tests.support.deploy import SIDES, UNITS, target_services
from tests.support.paths import DEPLOY, ROOT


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
        f"qnav@{s}.service" for s in target_services(side)]
    r = subprocess.run(["systemd-analyze", "verify", "--man=no", *[f"./{n}" for n in names]], cwd=units,
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and not r.stderr.strip(), r.stderr
