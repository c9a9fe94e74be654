"""qnav tune: the search space against the Params classes, the score, and a tiny resumable search."""
from __future__ import annotations

import json
import os
import random
import shutil

import pytest
import yaml

from services.lab import tune
from sim.scenario import SCENARIO_DIR


# ------------------------------------------------------------------- space
def test_space_matches_the_params_classes():
    tune.check_space()  # every name exists, is a number, bounds inside the field's own, default inside
    from services.launch import registry

    for d in tune.SPACE:
        P = registry.load(d.service).Params
        assert d.name in P.model_fields, d.key
    dflt = tune.defaults()
    assert tune.decode(tune.encode(dflt)) == dflt
    tune.validate(dflt)
    assert {d.key for d in tune.SPACE} >= {
        "target_tracker.kappa1", "target_tracker.kappa2", "target_tracker.alpha", "target_tracker.beta",
        "target_tracker.phi", "target_tracker.delta", "risk_manager.gamma_a", "risk_manager.gamma_b",
        "risk_manager.gamma_r", "rescuer.omega", "rescuer.imprecision_threshold", "pilot.max_dist_not_looking",
        "pilot.exp"}


def test_a_renamed_or_uncapped_parameter_fails_loudly():
    with pytest.raises(ValueError, match="kappa_one"):
        tune.check_space(tune.SPACE + (tune.Dim("target_tracker", "kappa_one", 0.1, 0.5),))
    with pytest.raises(ValueError, match="cap"):
        tune.check_space((tune.Dim("target_tracker", "kappa1", 0.3, 0.85, bid=True),))
    a = tune.defaults()["target_tracker"]["alpha"]
    with pytest.raises(ValueError, match="outside"):  # the default is not in [low, high]
        tune.check_space((tune.Dim("target_tracker", "alpha", 1.5 * a, 2.0 * a),))
    with pytest.raises(ValueError, match="own"):  # phi is at most 1
        tune.check_space((tune.Dim("target_tracker", "phi", 0.2, 1.5),))


def test_caps_and_the_bid_ordering_are_kept_everywhere_in_the_space():
    from services.communicator import CommunicatorParams
    from services.coordinator import CoordinatorParams
    from services.pilot import PilotParams

    keys = {d.key for d in tune.SPACE}
    assert not any(k.endswith(".caps") or k in ("pilot.avoid_bid", "pilot.look_bid_max") for k in keys)
    nav = CommunicatorParams().caps
    robot = CoordinatorParams().caps
    avoid = PilotParams().avoid_bid
    assert max(nav.values()) <= robot["communicator"] < avoid < robot["teleop"] == 1.0
    rng = random.Random(3)
    corners = [[0.0] * len(tune.SPACE), [1.0] * len(tune.SPACE)]
    for x in corners + [[rng.random() for _ in tune.SPACE] for _ in range(300)]:
        p = tune.decode(x)
        tune.validate(p)
        tt, rm, re = p["target_tracker"], p["risk_manager"], p["rescuer"]
        assert max(tt["kappa1"], tt["kappa2"]) <= nav["target_tracker"] and rm["gamma_r"] <= nav["risk_manager"]
        assert re["omega"] <= nav["rescuer"]
        assert re["omega"] >= max(tt["kappa1"], tt["kappa2"], rm["gamma_r"]) + tune.MARGIN - 1e-9
        assert re["imprecision_threshold"] > tune._fixed("rescuer.imprecision_ok")
        for d in tune.SPACE:
            assert d.low <= p[d.service][d.name] <= d.high


def test_score_is_success_first_then_time():
    def rec(reached, t):
        return {"scenario": "s", "start": 0, "seed": 1, "reached": reached, "sim_time_s": t,
                "failure": None if reached else "timeout", "wall_time_s": 1.0}

    n = 4
    w = 0.5 / n
    slow_but_sure = tune.evaluate_records([rec(True, 99.0)] * n, 100.0, w)
    fast_one_lost = tune.evaluate_records([rec(True, 1.0)] * (n - 1) + [rec(False, 100.0)], 100.0, w)
    fast = tune.evaluate_records([rec(True, 10.0)] * n, 100.0, w)
    assert fast["score"] > slow_but_sure["score"] > fast_one_lost["score"]
    assert fast_one_lost["success_rate"] == 0.75 and fast_one_lost["failures"] == {"timeout": 1}


# -------------------------------------------------------------- the search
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


# ------------------------------------------------------- shipped defaults
TUNED = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "sim", "tuned")


def test_shipped_defaults_are_the_tuned_parameters():
    """The defaults the services ship are the best of the recorded tuning run
    (services/lab/tuned/best.yaml, with its report): a default changed by hand, or a
    new tuning result not carried into the Params classes, fails here."""
    with open(os.path.join(TUNED, "best.yaml")) as f:
        best = yaml.safe_load(f)
    assert best and set(best) <= {d.service for d in tune.SPACE}
    assert tune.defaults() == best
    with open(os.path.join(TUNED, "report.json")) as f:
        report = json.load(f)
    assert report["best"]["params"] == best
