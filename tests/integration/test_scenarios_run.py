"""Every shipped scenario loads and runs; the map is built in simulation."""
from __future__ import annotations

import pytest

from schemas.messages import MapSnapshot, Sightings
from sim.scenario import load_scenario, shipped_scenarios
from services.launch.trial import run_trial

SCENARIOS = shipped_scenarios()


def test_the_four_classes_are_shipped():
    classes = {load_scenario(p).scenario_class for p in SCENARIOS}
    assert classes == {1, 2, 3, 4}


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_scenario_runs_and_vision_sees_landmarks(path):
    seen: set[int] = set()
    snaps: list[MapSnapshot] = []

    def tap(k, p, a):
        if k.endswith("vision/sightings"):
            seen.update(s.code for s in Sightings.model_validate_json(p).sightings)
        elif k.endswith("map_manager/snapshot"):
            snaps.append(MapSnapshot.model_validate_json(p))

    sc = load_scenario(path)
    rec = run_trial(sc, start=0, seed=0, max_time=20, taps=[("qnav/r1/**", tap)], timeout=120)
    assert rec["failure"] != "aborted" and rec["sim_time_s"] > 0
    assert sc.target in seen  # the target is initially visible (paper 6.2)
    assert seen <= {lm.code for lm in sc.landmarks}  # no false identification
    if len(sc.landmarks) >= 4:
        last = snaps[-1]
        assert last.regions and last.beta_units and len(last.located) >= 4
        for r in last.regions:
            assert set(r) <= set(last.located)
