"""qnav tune: the search space against the Params classes, the score and the shipped defaults
(a tiny resumable search: tests/integration/test_tune_search.py)."""
from __future__ import annotations

import json
import os
import random

import pytest
import yaml

from services.lab import tune
from tests.support.paths import ROOT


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


# ------------------------------------------------------- shipped defaults
TUNED = os.path.join(ROOT, "services", "lab", "tuned")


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
