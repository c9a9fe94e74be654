"""qnav experiment: seeds, plan, summary and Table 1 (the command itself, with trials, resume and
plots: tests/integration/test_experiment_cli.py)."""
from __future__ import annotations

import json
import os

import pytest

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


def _trial(name, start, seed, reached, cls=2, **kw):
    r = {"scenario": name, "class": cls, "start": start, "seed": seed, "trial": 0, "reached": reached,
         "failure": None if reached else "timeout", "sim_time_s": 30.0 if reached else 300.0, "wall_time_s": 3.0,
         "path_length_m": 5.0, "final_distance_m": 0.3 if reached else 0.8, "collisions": 3, "target_bumps": 1,
         "diverting_targets": 0, "optimal_path_m": 4.0, "path_ratio": 1.25,
         "winning_bids": {"motion": {"target_tracker": 5}, "camera": {"risk_manager": 5}}}
    r.update(kw)
    return r


def test_failed_trials_are_plotted_first_then_a_sample():
    recs = [_trial(f"s{i}", 0, i, reached=i % 3 != 0) for i in range(12)]
    chosen = ex.sample_for_plots(recs, 6, seed=1)
    failed = sorted(r["scenario"] for r in recs if not r["reached"])
    assert [r["scenario"] for r in chosen[:4]] == failed              # every failure, before anything else
    assert all(r["reached"] for r in chosen[4:]) and len(chosen) == 6
    assert [r["scenario"] for r in ex.sample_for_plots(recs, 2, seed=1)] == failed[:2]


def test_table_lists_failures_with_their_plots_and_the_efficiency_medians(tmp_path):
    recs = [_trial("a", 0, 11, True), _trial("b", 1, 22, False), _trial("c", 0, 33, True, path_ratio=2.0)]
    summary = ex.summarise(recs)
    e = summary["classes"]["2"]
    assert e["path_ratio"] == 1.25 and e["path_ratio_reached"] == 1.625
    assert e["other_bumps"] == 2 and e["target_bumps"] == 1 and e["timeouts_within_1m"] == 1
    plots = [str(tmp_path / "plots" / f"b_s1_22_{k}.png") for k in ("map", "target", "bids")]
    table = ex.render_table(summary, {"out": str(tmp_path)}, plots, failures=[r for r in recs if not r["reached"]])
    assert "## Failures" in table and "| b | 2 | 1 | 22 | timeout |" in table
    assert "[map](plots/b_s1_22_map.png)" in table
    assert "| 2 | 3 | 1.25 | 1.625 | 2 | 1 | 0 | 1 | 0 |" in table
