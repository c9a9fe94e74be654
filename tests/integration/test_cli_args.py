"""Bad arguments and environment values (issue 14): one line naming what was
wrong and a non-zero exit, before any work starts (no trial, no process).

Most cases call ``services.cli.main`` in this process (a case that let a
trial start would write its record and exit 0, and fail); the ``--out``
checks run ``python -m services.cli`` as a user does, for the exit status
and stderr of a real process."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from services.launch.trial import run_trial
from tests.support.paths import CLASS1, ROOT


def qnav(*args: str, env: dict | None = None, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "services.cli", *args], capture_output=True, text=True,
                          timeout=timeout, cwd=ROOT, env={**os.environ, **(env or {})})


@pytest.fixture
def qnav_here(monkeypatch, capsys):
    """``qnav ARGS`` in this process: (exit status, stdout, stderr)."""
    from services.cli import main

    def run(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
        monkeypatch.chdir(ROOT)
        for k, v in (env or {}).items():
            monkeypatch.setenv(k, v)
        capsys.readouterr()
        try:
            code = main(list(args))
        except SystemExit as e:  # argparse's own errors
            code = e.code if isinstance(e.code, int) else 1
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess(args, code, out, err)
    return run


def _params(tmp_path, text: str) -> str:
    p = tmp_path / "params.yaml"
    p.write_text(text)
    return str(p)


CASES = [
    (["--start", "4"], {}, "start 4", "starts 0 to 3"),
    (["--start", "-1"], {}, "--start", "0 or more"),
    (["--max-time", "nan"], {}, "--max-time", "finite"),
    (["--max-time", "inf"], {}, "--max-time", "finite"),
    (["--max-time", "-5"], {}, "--max-time", "above 0"),
    (["--max-time", "0"], {}, "--max-time", "above 0"),
    (["--seed", "-3"], {}, "--seed", "0 or more"),
    (["--params", "{refused}"], {}, "pilot: bad parameter max_speed", "less than or equal"),
    (["--params", "{unknown_name}"], {}, "pilot: unknown parameter 'max_sped'", "known:"),
    (["--params", "{unknown_service}"], {}, "unknown service 'piolt'", "known:"),
    ([], {"QNAV_PILOT_MAX_SPEED": "fast"}, "QNAV_PILOT_MAX_SPEED='fast'", "valid number"),
    ([], {"QNAV_PILOT_MAX_SPED": "0.3"}, "QNAV_PILOT_MAX_SPED", "names no parameter"),
]
PARAMS = {"refused": "pilot: {max_speed: 99}\n", "unknown_name": "pilot: {max_sped: 0.3}\n",
          "unknown_service": "piolt: {max_speed: 0.3}\n"}


@pytest.mark.parametrize("args,env,names,reason", CASES, ids=[" ".join(c[0]) or next(iter(c[1])) for c in CASES])
def test_a_bad_argument_of_qnav_run_is_one_line_before_any_work(tmp_path, qnav_here, args, env, names, reason):
    args = [_params(tmp_path, PARAMS[a[1:-1]]) if a.startswith("{") else a for a in args]
    out = tmp_path / "out"
    r = qnav_here("run", CLASS1, "--out", str(out), *args, env=env)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and names in lines[0] and reason in lines[0], r.stderr
    assert "Traceback" not in r.stderr and r.stdout == ""
    assert not (out / "trial.json").exists()  # no trial ran


@pytest.mark.parametrize("where", ["file", "under-a-file", "unwritable"])
def test_out_is_checked_first(tmp_path, where):
    f = tmp_path / "a_file"
    f.write_text("x")
    if where == "unwritable" and os.geteuid() == 0:
        pytest.skip("root writes everywhere")
    path = {"file": f, "under-a-file": f / "sub", "unwritable": tmp_path / "ro" / "out"}[where]
    if where == "unwritable":
        (tmp_path / "ro").mkdir(mode=0o500)
    r = qnav("run", CLASS1, "--out", str(path), "--start", "9")  # --out is named, not the start
    assert r.returncode == 2 and r.stderr.strip().splitlines() == [r.stderr.strip()], r.stderr
    assert r.stderr.startswith(f"--out {path}:"), r.stderr


def test_qnav_up_with_a_start_that_does_not_exist_is_one_line(tmp_path, qnav_here):
    r = qnav_here("up", CLASS1, "--start", "9", "--out", str(tmp_path / "o"))
    assert r.returncode == 2 and r.stderr.strip() == f"start 9: {CLASS1} has starts 0 to 3", r.stderr


@pytest.mark.parametrize("cmd", [["up", CLASS1, "--max-time", "nan"], ["sim", CLASS1, "--start", "-1"],
                                 ["experiment", CLASS1, "--workers", "0"], ["service", "pilot", "--dt", "0"],
                                 ["up", CLASS1, "--port", "70000"]])
def test_other_commands_refuse_bad_numbers_in_one_line(cmd, qnav_here):
    r = qnav_here(*cmd)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr, r.stderr


def test_an_aborted_trial_records_the_simulated_time_it_reached():
    rec = run_trial(CLASS1, timeout=0.5)   # the wall-clock limit stops it half way
    assert rec["failure"] == "aborted" and not rec["reached"]
    assert rec["sim_time_s"] > 0.0
    json.dumps(rec)
