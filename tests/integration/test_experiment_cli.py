"""qnav experiment from the command line: real trials, the summary, Table 1,
plots and resuming."""
from __future__ import annotations

import json
import os

import pytest
import yaml

from services.lab import experiment as ex
from sim.scenario import SCENARIO_DIR


@pytest.mark.timeout(120)
def test_experiment_command_writes_everything_and_resumes(tmp_path, capsys):
    from services.cli import main

    # class 1 from one start only, short trials: the machinery, not the navigation
    with open(os.path.join(SCENARIO_DIR, "class1_single.yaml")) as f:
        data = yaml.safe_load(f)
    data["name"] = "one_start"
    data["starts"] = data["starts"][:1]
    scn = tmp_path / "one_start.yaml"
    scn.write_text(yaml.safe_dump(data))
    out = tmp_path / "exp"
    args = ["experiment", str(scn), "--trials", "1", "--workers", "1", "--max-time", "6", "--out", str(out),
            "--quiet", "--json"]

    assert main(args + ["--plots", "1"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    e = summary["classes"]["1"]
    assert e["trials"] == 1 and set(e["winning_bids"]) == {"motion", "camera"}
    assert set(e["winning_bids"]["motion"]) >= {"TT", "RE", "PS"}
    assert set(e["winning_bids"]["camera"]) >= {"TT", "RM", "RE", "PS"}
    assert summary["scenarios"]["one_start"]["trials"] == 1
    recs = ex.read_records(str(out / "trials.jsonl"))
    assert len(recs) == 1 and recs[0]["seed"] == ex.trial_seed(0, "one_start", 0, 0) and recs[0]["trial"] == 0
    assert recs[0]["failure"] != "error", recs[0].get("error")
    assert json.loads((out / "summary.json").read_text()) == summary
    table = (out / "table.md").read_text()
    assert "| 1 | measured | 1 |" in table and "| 1 | paper |" in table
    pngs = sorted(p.name for p in (out / "plots").iterdir())
    assert [p.rsplit("_", 1)[1] for p in pngs] == ["bids.png", "map.png", "target.png"]
    assert all((out / "plots" / p).stat().st_size > 10_000 for p in pngs)

    # a second run into the same directory needs --resume; resuming runs only what is missing
    assert main(args) == 2
    assert "pass --resume" in capsys.readouterr().err
    assert main(args + ["--resume", "--plots", "0"]) == 0
    assert len(ex.read_records(str(out / "trials.jsonl"))) == 1
    assert main(args + ["--resume", "--plots", "0", "--trials", "2"]) == 0
    recs = ex.read_records(str(out / "trials.jsonl"))
    assert sorted(r["trial"] for r in recs) == [0, 1] and recs[0] == ex.read_records(str(out / "trials.jsonl"))[0]
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["classes"]["1"]["trials"] == 2
