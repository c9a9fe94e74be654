"""qnav tune from the command line: a tiny search (real trials on two workers)
that writes the best parameters, resumes, rebuilds lost lines and rechecks."""
from __future__ import annotations

import json
import os
import shutil

import pytest
import yaml

from services.lab import tune
from sim.scenario import SCENARIO_DIR


def _one_start(tmp_path, name, start):
    with open(os.path.join(SCENARIO_DIR, "class1_single.yaml")) as f:
        data = yaml.safe_load(f)
    data["name"] = name
    data["starts"] = [data["starts"][start]]
    p = tmp_path / f"{name}.yaml"
    p.write_text(yaml.safe_dump(data))
    return str(p)


def _lines(path):
    return tune.read_jsonl(str(path))


@pytest.mark.timeout(120)
def test_tiny_tune_writes_best_params_and_resumes(tmp_path, capsys):
    from services.cli import build_parser, main
    from services.launch.config import file_and_env_params, load_params_file

    # class 1 from one start, one trial per evaluation: the machinery, not the navigation
    train, hold = _one_start(tmp_path, "one_a", 0), _one_start(tmp_path, "one_b", 1)
    out = tmp_path / "tune"
    args = ["tune", train, "--holdout", hold, "--popsize", "2", "--max-time", "25", "--workers", "2",
            "--out", str(out), "--quiet", "--json"]

    assert main(args + ["--budget", "3"]) == 0
    report = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    evals = _lines(out / "evals.jsonl")
    train_evals = sorted(e["eval"] for e in evals if e["phase"] == "train")
    assert train_evals == [0, 1, 2]
    trials = _lines(out / "trials.jsonl")
    assert all(t.get("failure") != "error" for t in trials), [t.get("error") for t in trials]
    assert report["evaluations"] == 3 and report["default"]["train"]["trials"] == 1
    assert report["default"]["holdout"]["trials"] == 1 and report["best"]["holdout"] is not None
    assert report["default"]["params"] == tune.defaults()
    for name in ("best.yaml", "report.json", "report.md", "tune.json", "search.json"):
        assert (out / name).exists(), name
    assert "| defaults (eval 0) | holdout |" in (out / "report.md").read_text()

    # best.yaml is a parameters file that qnav run, up and experiment take
    best = str(out / "best.yaml")
    params = load_params_file(best)
    assert params == report["best"]["params"]
    assert set(params) <= {"target_tracker", "risk_manager", "rescuer", "pilot"}
    tune.validate(params)
    assert file_and_env_params(best) == params
    p = build_parser()
    for cmd in (["run", train], ["up", train], ["experiment", train]):
        assert p.parse_args(cmd + ["--params", best]).params == best
    assert main(["run", train, "--params", best, "--max-time", "2", "--json"]) in (0, 1)
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["scenario"] == "one_a"

    # a second search into the same directory needs --resume (or --overwrite)
    assert main(args + ["--budget", "3"]) == 2
    assert "pass --resume" in capsys.readouterr().err
    # resuming with the same budget runs nothing; a larger one only the new evaluations
    n_trials = len(_lines(out / "trials.jsonl"))
    assert main(args + ["--budget", "3", "--resume"]) == 0
    assert len(_lines(out / "trials.jsonl")) == n_trials and len(_lines(out / "evals.jsonl")) == len(evals)
    assert main(args + ["--budget", "4", "--resume"]) == 0
    evals4 = _lines(out / "evals.jsonl")
    assert sorted(e["eval"] for e in evals4 if e["phase"] == "train") == [0, 1, 2, 3]
    assert evals4[:len(evals)] == evals  # the finished ones are kept, not re-run
    trials4 = _lines(out / "trials.jsonl")
    assert trials4[:n_trials] == trials[:n_trials] and len(trials) == n_trials
    new = [t for t in trials4[n_trials:] if t["eval"] == 3]
    assert len(new) == 1  # one trial for the one new evaluation (and maybe the hold-out of a new best)

    # an evaluation whose trials were recorded but whose line was lost is rebuilt without running them
    keep = [e for e in evals4 if e["eval"] != 3]
    (out / "evals.jsonl").write_text("".join(json.dumps(e) + "\n" for e in keep))
    assert main(args + ["--budget", "4", "--resume"]) == 0
    assert len(_lines(out / "trials.jsonl")) == len(trials4)
    again = {e["eval"]: e for e in _lines(out / "evals.jsonl") if e["phase"] == "train"}
    old3 = next(e for e in evals4 if e["eval"] == 3)
    assert again[3]["x"] == old3["x"] and again[3]["score"] == old3["score"]

    # the resumed search is the uninterrupted one: from its trials alone (no evals.jsonl), a new search
    # asks for the same points, so it finds every trial it needs already run
    fresh = tmp_path / "fresh"
    fresh.mkdir()
    shutil.copy(out / "trials.jsonl", fresh / "trials.jsonl")
    assert main([a if a != str(out) else str(fresh) for a in args] + ["--budget", "4", "--resume"]) == 0
    assert len(_lines(fresh / "trials.jsonl")) == len(trials4)
    f = {e["eval"]: e for e in _lines(fresh / "evals.jsonl")}
    assert {i: e["x"] for i, e in f.items() if e["phase"] == "train"} == {i: e["x"] for i, e in again.items()}
    assert (fresh / "best.yaml").read_text() == (out / "best.yaml").read_text()

    # a recheck runs the best and the defaults on new seeds, and chooses by all their trials
    assert main(args + ["--budget", "4", "--resume", "--recheck", "1", "--recheck-trials", "1"]) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    rows = rep["recheck"]["candidates"]
    top = max((e for e in again.values()), key=lambda e: e["score"])
    assert {r["eval"] for r in rows} == {top["eval"], 0}
    seeds_search = {t["seed"] for t in _lines(out / "trials.jsonl") if isinstance(t["eval"], int)}
    re_trials = [t for t in _lines(out / "trials.jsonl") if str(t["eval"]).startswith("recheck:")]
    assert len(re_trials) == len(rows) and not {t["seed"] for t in re_trials} & seeds_search
    for r in rows:
        assert r["all"]["trials"] == 2 and r["recheck"]["trials"] == 1
    chosen = max(rows, key=lambda r: r["all"]["score"])
    assert rep["best"]["eval"] == chosen["eval"]
    assert "Recheck:" in (out / "report.md").read_text()
    assert load_params_file(str(out / "best.yaml")) == again[chosen["eval"]]["params"]
    # resumed with more recheck trials: only the new ones run
    def n_recheck() -> int:
        return sum(1 for t in _lines(out / "trials.jsonl") if str(t["eval"]).startswith("recheck:"))
    n_before = n_recheck()
    assert main(args + ["--budget", "4", "--resume", "--recheck", "1", "--recheck-trials", "2"]) == 0
    rep2 = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert n_recheck() == n_before + len(rows)
    assert all(r["all"]["trials"] == 3 and r["recheck"]["trials"] == 2 for r in rep2["recheck"]["candidates"])

    # settings that change scores cannot change on resume
    assert main([a if a != "25" else "20" for a in args] + ["--budget", "4", "--resume"]) == 2
    assert "max_time" in capsys.readouterr().err
    assert main(args + ["--budget", "4", "--resume", "--camera", "model"]) == 2
    assert "camera" in capsys.readouterr().err


@pytest.mark.timeout(120)
def test_tune_with_the_sensor_model_runs_every_trial_in_it(tmp_path, capsys):
    from services.cli import main

    train = _one_start(tmp_path, "one_a", 0)
    out = tmp_path / "tune"
    assert main(["tune", train, "--budget", "1", "--max-time", "15", "--workers", "1", "--out", str(out), "--quiet",
                 "--camera", "model"]) == 0
    trials = _lines(out / "trials.jsonl")
    assert trials and all(t["camera"] == "model" for t in trials), trials
    assert json.loads((out / "tune.json").read_text())["camera"] == "model"
