"""qnav experiment: seeds, summary, Table 1, resume, plots and the CLI."""
from __future__ import annotations

import json
import os

import pytest
import yaml

from services.lab import experiment as ex
from sim.scenario import SCENARIO_DIR


def _rec(scenario="s", cls=4, start=0, seed=1, reached=True, failure=None, dt=0, motion=None, camera=None,
         sim=10.0, path=3.0, wall=1.0):
    return {"scenario": scenario, "class": cls, "start": start, "seed": seed, "mode": "inproc", "reached": reached,
            "failure": failure, "sim_time_s": sim, "wall_time_s": wall, "path_length_m": path,
            "final_distance_m": 0.3, "collisions": 0, "diverting_targets": dt,
            "winning_bids": {"motion": motion or {}, "camera": camera or {}}, "trajectory_sha256": "x"}


def test_trial_seeds_are_reproducible_and_distinct():
    a = [ex.trial_seed(7, "class1_single", s, i) for s in range(4) for i in range(20)]
    assert a == [ex.trial_seed(7, "class1_single", s, i) for s in range(4) for i in range(20)]
    assert len(set(a)) == len(a)
    assert ex.trial_seed(8, "class1_single", 0, 0) != a[0]
    assert all(0 <= x < 2 ** 31 for x in a)


def test_plan_covers_every_start_and_interleaves():
    path = os.path.join(SCENARIO_DIR, "class4_walls.yaml")
    jobs = ex.plan([path], 3, seed=0)
    assert len(jobs) == 3 * 3  # three starts
    assert len({j.key for j in jobs}) == len(jobs)
    assert [j.start for j in jobs[:3]] == [0, 1, 2]  # one of each start first
    assert [j.key for j in ex.plan([path], 3, seed=0)] == [j.key for j in jobs]
    # more trials keep the first ones' seeds, so a resumed experiment can grow
    assert {j.key for j in jobs} <= {j.key for j in ex.plan([path], 5, seed=0)}


def test_summary_maps_agents_and_counts_like_table_1():
    recs = [
        _rec(seed=1, dt=0, motion={"target_tracker": 70, "pilot": 20, "rescuer": 10},
             camera={"risk_manager": 50, "pilot": 50}, sim=10, path=2),
        _rec(seed=2, dt=1, reached=False, failure="false_arrival", motion={"target_tracker": 100},
             camera={"risk_manager": 100}, sim=20, path=4),
        _rec(seed=3, dt=2, reached=False, failure="timeout", motion={"teleop": 100}, sim=30, path=6),
        _rec(seed=4, dt=1, scenario="t", cls=1),
    ]
    s = ex.summarise(recs)
    assert set(s) == {"classes", "scenarios"}
    c4 = s["classes"]["4"]
    assert c4["trials"] == 3 and c4["success_rate"] == pytest.approx(1 / 3, abs=1e-3)
    assert c4["diverting_targets"] == {"0": 1, "1": 1, "2": 1}
    assert c4["failures"] == {"false_arrival": 1, "timeout": 1}
    assert c4["winning_bids"]["motion"] == {"TT": 56.7, "RE": 3.3, "PS": 6.7, "other": 33.3}
    assert c4["winning_bids"]["camera"] == {"TT": 0.0, "RM": 75.0, "RE": 0.0, "PS": 25.0}
    assert c4["sim_time_s"] == 20 and c4["path_length_m"] == 4
    assert s["scenarios"]["t"]["class"] == 1 and s["classes"]["1"]["success_rate"] == 1.0
    assert ex.dt_cell({"0": 5, "1": 11, "2": 4}) == "0:25 1:55 2:20"
    assert ex.dt_cell({"0": 3}) == "0"

    md = ex.render_table(s)
    assert "| 4 | paper | 20 per start | 85 | 0:25 1:55 2:20 | 71 | 1 | 28 | 1 | 52 | 0 | 47 |" in md
    assert "| 4 | measured | 3 | 33 | 0:33 1:33 2:33 | 57 | 3 | 7 | 0 | 75 | 0 | 25 |" in md
    assert "false_arrival in 1" in md and "timeout in 1" in md
    assert "| 3 | paper |" in md  # the paper's rows are there even for classes not run


def test_read_records_skips_a_torn_last_line(tmp_path):
    p = tmp_path / "trials.jsonl"
    p.write_text(json.dumps(_rec(seed=1)) + "\n" + json.dumps(_rec(seed=2)) + "\n" + '{"scenario": "s", "sta')
    assert [r["seed"] for r in ex.read_records(str(p))] == [1, 2]


def test_sim_bench_is_registered():
    import importlib

    from services.lab.bench import BENCHES

    mod, _, fn = BENCHES["sim"].partition(":")
    assert callable(getattr(importlib.import_module(mod), fn))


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
