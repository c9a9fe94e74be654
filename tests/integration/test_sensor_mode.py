"""The fast sensor mode end to end (issue 18): `--camera model` trials, over Zenoh too, and `qnav sensor-model`."""
from __future__ import annotations

import json
import subprocess

import pytest

from schemas import keys
from services.launch.supervisor import qnav_cmd
from services.launch.trial import TrialError, run_trial
from sim.scenario import load_scenario
from sim.sensor_model import SensorModel
from tests.support.paths import CLASS1, ROOT, SCENARIO_DIR

CLASS3 = f"{SCENARIO_DIR}/class3_landmarks.yaml"


def test_a_model_trial_reaches_the_target_with_labels_and_no_frames():
    seen: dict[str, int] = {}

    def tap(key, payload, attachment):
        seen[key] = seen.get(key, 0) + 1

    rec = run_trial(CLASS1, start=0, seed=3, max_time=60, camera="model", taps=[("qnav/**", tap)])
    assert rec["reached"], rec
    assert rec["camera"] == "model"
    assert seen.get(keys.key("r1", "base", "labels"), 0) > 50
    assert keys.key("r1", "base", "frame") not in seen
    assert seen.get(keys.key("r1", "vision", "sightings"), 0) == seen[keys.key("r1", "base", "labels")]
    again = run_trial(CLASS1, start=0, seed=3, max_time=60, camera="model")
    assert again["trajectory_sha256"] == rec["trajectory_sha256"]
    rendered = run_trial(CLASS1, start=0, seed=3, max_time=60)
    assert rendered["camera"] == "render" and rendered["reached"]


def test_a_camera_that_is_neither_is_refused():
    with pytest.raises(TrialError, match="camera must be 'render' or 'model'"):
        run_trial(CLASS1, start=0, seed=0, max_time=5, camera="lidar")


@pytest.mark.timeout(240)
def test_a_model_trial_over_zenoh_is_the_same_trial_as_inproc():
    a = run_trial(CLASS3, start=0, seed=2, mode="inproc", max_time=30, camera="model")
    b = run_trial(CLASS3, start=0, seed=2, mode="zenoh", max_time=30, camera="model", timeout=180)
    assert a["trajectory_sha256"] == b["trajectory_sha256"]
    assert a["winning_bids"] == b["winning_bids"]


def test_sensor_model_fit_writes_a_model_that_loads_and_check_reads_it(tmp_path):
    out = tmp_path / "m.json"
    r = subprocess.run(qnav_cmd("sensor-model", "fit", CLASS1, "--max-time", "6", "--workers", "1", "--quiet",
                                "--json", "--out", str(out)), capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    fitted = json.loads(r.stdout.strip().splitlines()[-1])
    assert fitted["trials"] == len(load_scenario(CLASS1).starts)
    assert fitted["labels_in_view"] > 0 and 0 < fitted["found"] <= fitted["labels_in_view"]
    m = SensorModel.load(str(out))
    assert int(m.seen.sum()) == fitted["labels_in_view"] and int(m.found.sum()) == fitted["found"]
    r = subprocess.run(qnav_cmd("sensor-model", "check", CLASS1, "--model", str(out), "--max-time", "6",
                                "--workers", "1", "--quiet", "--json"), capture_output=True, text=True,
                       timeout=240, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert res["labels"] > 0 and 0 <= res["predicted"] <= res["labels"]


def test_sensor_model_refuses_a_directory_and_a_bad_model(tmp_path):
    r = subprocess.run(qnav_cmd("sensor-model", "fit", CLASS1, "--out", str(tmp_path)), capture_output=True,
                       text=True, timeout=60, cwd=ROOT)
    assert r.returncode != 0 and "is a directory" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    r = subprocess.run(qnav_cmd("sensor-model", "check", CLASS1, "--model", str(bad), "--max-time", "2"),
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode != 0 and "bad.json" in r.stderr and len(r.stderr.strip().splitlines()) == 1


def test_an_experiment_resumed_with_the_other_camera_is_refused(tmp_path):
    out = tmp_path / "exp"
    base = ["experiment", CLASS1, "--trials", "1", "--max-time", "3", "--plots", "0", "--workers", "1", "--quiet",
            "--out", str(out)]
    r = subprocess.run(qnav_cmd(*base, "--camera", "model"), capture_output=True, text=True, timeout=240, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    recs = [json.loads(line) for line in (out / "trials.jsonl").read_text().splitlines()]
    assert recs and all(rec["camera"] == "model" for rec in recs)
    r = subprocess.run(qnav_cmd(*base, "--resume"), capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert r.returncode != 0 and "--camera model" in r.stderr and len(r.stderr.strip().splitlines()) == 1
