"""The wire contract."""
from __future__ import annotations

import json
import os

import pytest
from pydantic import ValidationError

from schemas import keys
from schemas.export import schemas
from schemas.fuzzy import ALPHA_LEVELS, FuzzyMsg
from schemas.messages import MODELS, Bid, CameraFrameHeader, Look, Move, Stop
from tests.support.paths import ROOT


def test_committed_json_schemas_are_current():
    d = os.path.join(ROOT, "schemas", "json")
    want = schemas()
    have = {f[:-5] for f in os.listdir(d) if f.endswith(".json")}
    assert have == set(want), "run: qnav schemas export schemas/json"
    for name, schema in want.items():
        with open(os.path.join(d, f"{name}.json")) as f:
            assert json.load(f) == json.loads(json.dumps(schema)), f"{name}.json is stale: run qnav schemas export schemas/json"


def test_every_topic_has_a_model_in_schemas():
    for path, t in keys.TOPICS.items():
        assert t.model in MODELS, path
    assert keys.topic_for_key("qnav/r1/vision/sightings").name == "sightings"
    assert keys.topic_for_key("qnav/r1/rescuer/nav_bid").model is Bid
    assert keys.topic_for_key("qnav/r1/nobody/nothing") is None
    assert keys.topic_for_key("other/r1/vision/sightings") is None


def test_bid_names_bidder_resource_action_and_value():
    b = Bid(stamp=1.0, sender="rescuer", bidder="rescuer", resource="motion", action=Stop(), value=0.9)
    assert Bid.model_validate_json(b.model_dump_json()) == b
    with pytest.raises(ValidationError):
        Bid(stamp=0, sender="x", bidder="x", resource="camera", action=Move(direction=0.0), value=0.5)
    with pytest.raises(ValidationError):
        Bid(stamp=0, sender="x", bidder="x", resource="motion", action=Look(pan=0.0), value=0.5)
    with pytest.raises(ValidationError):
        Bid(stamp=0, sender="x", bidder="x", resource="motion", action=Stop(), value=-0.1)
    with pytest.raises(ValidationError):
        Bid(stamp=0, sender="bad name!", bidder="x", resource="motion", action=Stop(), value=0.1)


def test_fuzzy_numbers_travel_as_nested_alpha_cuts():
    n = len(ALPHA_LEVELS)
    ok = FuzzyMsg(lo=tuple(range(n)), hi=tuple(2 * n - i for i in range(n)))
    assert FuzzyMsg.model_validate_json(ok.model_dump_json()) == ok
    with pytest.raises(ValidationError):  # not nested
        FuzzyMsg(lo=(0,) * n, hi=tuple(float(i) for i in range(n)))
    with pytest.raises(ValidationError):  # wrong number of levels
        FuzzyMsg(lo=(0.0,), hi=(1.0,))
    with pytest.raises(ValidationError):
        FuzzyMsg.model_validate_json(json.dumps({"lo": [0] * n, "hi": [1] * (n - 1) + [1e999]}))


def test_camera_frames_carry_raw_bytes_with_a_typed_header():
    t = keys.TOPICS["base/frame"]
    assert t.binary and t.model is CameraFrameHeader
    h = CameraFrameHeader(stamp=0, sender="base", width=4, height=2, pan=0, tilt=0, hfov=0.78)
    assert "pixels" not in h.model_dump_json() and len(h.model_dump_json()) < 200
