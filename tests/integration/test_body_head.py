"""A robot with its camera fixed reaches the target, its looks done by turning the base (issue 16, item 2)."""
import os

from services.launch.config import load_params_file
from services.launch.trial import run_trial

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_class1_with_the_head_locked_and_the_body_as_head_reaches_the_target():
    params = load_params_file(os.path.join(ROOT, "deploy", "params", "fixed_camera.yaml"))
    assert params["base"]["pan_limit_deg"] < 1e-3 and "body_head" in params
    rec = run_trial(os.path.join(ROOT, "sim", "scenarios", "class1_single.yaml"), start=0, seed=0, params=params)
    assert rec["reached"], rec["failure"]
    assert rec["winning_bids"]["motion"].get("body_head", 0) > 0  # the initial scan was turned by the body
