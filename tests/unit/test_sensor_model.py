"""The fast sensor mode (issue 18): labels read from the truth, a fitted detection model, Vision on them."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from schemas import label as L
from schemas.messages import LabelDetections
from services.vision import detector as D
from sim import sensor_model as SM
from sim.camera import Camera, Landmark, Wall

pytestmark = pytest.mark.unit

CAM = Camera()


def _view(d: float = 2.0, scale: float = 1.0, yaw: float = 0.0, occluders=()):
    lm = Landmark(7, d, 0.0, scale, None, math.pi)      # a side faces the camera at the origin, looking along +x
    tilt = math.atan2(L.label_centre_z(scale) - L.CAMERA_HEIGHT, d)
    return SM.label_views(CAM, 0.0, 0.0, L.CAMERA_HEIGHT, yaw, tilt, [lm], list(occluders)), tilt


def _det(v: SM.LabelView) -> D.Detection:
    return D.Detection(code=v.code, u=v.u, v=v.v, bar_height_px=v.bar_height_px, bar_width_px=v.bar_width_px,
                       threshold_count=7, top_v=v.top_v, bottom_v=v.bottom_v, cos_view=v.cos_view, skew=v.skew,
                       contrast=v.contrast, bars_u=v.bars_u)


def test_a_label_straight_ahead_is_measured_as_the_pinhole_says():
    views, tilt = _view(2.0)
    assert len(views) == 1
    v = views[0]
    assert v.code == 7 and v.framed and v.visible > 0.97
    assert v.cos_view == pytest.approx(1.0, abs=1e-6)
    assert abs(v.skew) < 1e-3
    # the sheet is 0.15 m in front of the box's centre: the bars' height over the distance
    d_label = 2.0 - 0.5 * L.BOX_SIDE_M
    assert v.bar_height_px == pytest.approx(CAM.fx * L.BAR_HEIGHT_M / d_label, rel=0.02)
    # Vision ranges the unperturbed view to the box's centre within 1 %
    s = D.sighting(_det(v), CAM.intrinsics, 0.0, tilt)
    assert s is not None and s.range_m == pytest.approx(2.0, rel=0.01)
    assert abs(s.heading_rad) < math.radians(0.5)


def test_the_views_agree_with_the_rendered_detector():
    lm = Landmark(12, 2.5, 0.4, 1.0, None, math.pi + 0.3)
    tilt = math.atan2(L.label_centre_z(1.0) - L.CAMERA_HEIGHT, 2.5)
    img = CAM.render(0.0, 0.0, L.CAMERA_HEIGHT, 0.0, tilt, [lm], [], rng=np.random.default_rng(3))
    dets = [d for d in D.detect(img) if d.code == 12]
    views = SM.label_views(CAM, 0.0, 0.0, L.CAMERA_HEIGHT, 0.0, tilt, [lm], [])
    assert dets and views
    d, v = dets[0], max(views, key=lambda x: x.visible * x.cos_view)
    assert abs(d.u - v.u) < 1.0 and abs(d.top_v - v.top_v) < 1.0 and abs(d.bottom_v - v.bottom_v) < 1.0
    assert d.cos_view == pytest.approx(v.cos_view, abs=0.05)
    assert math.copysign(1, d.skew) == math.copysign(1, v.skew)


def test_a_wall_in_front_hides_the_label_and_the_frame_edge_cuts_it():
    wall = Wall(1.0, -1.0, 1.0, 1.0, 1.0)
    views, _ = _view(2.0, occluders=[wall])
    assert views and views[0].visible < 0.05
    # turned so that the label sits at the frame's edge: partly out of the frame, not framed
    half = math.radians(L.CAMERA_HFOV_DEG) / 2
    views, _ = _view(2.0, yaw=half)
    assert views and not views[0].framed and views[0].visible < 0.8


def _model(p_found: float) -> SM.SensorModel:
    shape = (2, len(SM.VIS_EDGES) - 1, len(SM.HEIGHT_EDGES) - 1, len(SM.COS_EDGES) - 1)
    seen = np.full(shape, 100)
    found = np.round(seen * p_found).astype(int)
    nh = len(SM.HEIGHT_EDGES) - 1
    return SM.SensorModel({"seen": seen.ravel().tolist(), "found": found.ravel().tolist(),
                           "noise": {"u": [[0.0, 0.1]] * nh, "top": [[0.1, 0.1]] * nh, "bottom": [[-0.1, 0.1]] * nh,
                                     "cos_sd": 0.01, "skew_sd": 0.001}})


def test_the_model_finds_as_often_as_its_table_says_and_draws_reproducibly():
    views, _ = _view(2.0)
    never, always = _model(0.0), _model(1.0)
    rng = np.random.default_rng(0)
    assert never.detect(views * 50, rng) == []
    a = always.detect(views, np.random.default_rng(5))
    b = always.detect(views, np.random.default_rng(5))
    assert a == b and len(a) == 1
    # the fitted bias: the bars read 0.2 px shorter
    assert a[0]["bar_height_px"] == pytest.approx(views[0].bar_height_px - 0.2, abs=0.6)
    half = _model(0.5)
    n = len(half.detect(views * 2000, np.random.default_rng(1)))
    assert 900 < n < 1100


def test_a_sparse_cell_falls_back_to_the_coarser_table():
    shape = (2, len(SM.VIS_EDGES) - 1, len(SM.HEIGHT_EDGES) - 1, len(SM.COS_EDGES) - 1)
    seen = np.zeros(shape, int)
    found = np.zeros(shape, int)
    seen[1, 5, 6, 0], found[1, 5, 6, 0] = 100, 20      # enough samples: its own rate
    seen[1, 5, 6, 1], found[1, 5, 6, 1] = 3, 3         # too few: the rate over the heights' row (23 / 103)
    nh = len(SM.HEIGHT_EDGES) - 1
    m = SM.SensorModel({"seen": seen.ravel().tolist(), "found": found.ravel().tolist(),
                        "noise": {"u": [[0, 0.1]] * nh, "top": [[0, 0.1]] * nh, "bottom": [[0, 0.1]] * nh,
                                  "cos_sd": 0.0, "skew_sd": 0.0}})
    assert m.p[1, 5, 6, 0] == pytest.approx(0.2)
    assert m.p[1, 5, 6, 1] == pytest.approx(23 / 103)


def test_a_bad_model_file_is_refused_naming_it(tmp_path):
    p = tmp_path / "m.json"
    p.write_text(json.dumps({"seen": [1], "found": [2], "noise": {}}))
    with pytest.raises(ValueError, match="m.json"):
        SM.SensorModel.load(str(p))
    with pytest.raises(ValueError, match="nothing.json"):
        SM.SensorModel.load(str(tmp_path / "nothing.json"))


def test_the_shipped_model_loads_and_reads_a_close_label_almost_always():
    m = SM.SensorModel.load()
    views, _ = _view(1.5)
    assert m.probability(views[0]) > 0.9
    far, _ = _view(9.0, scale=1.0)          # a standard label at 9 m: bars of about 7 px
    assert not far or m.probability(far[0]) < m.probability(views[0])
    assert m.data["fitted"]["labels_in_view"] > 10000


def test_vision_confirms_and_ranges_labels_a_camera_found_itself():
    from services.vision.service import Vision

    views, tilt = _view(2.0)
    det = SM.SensorModel.detect(_model(1.0), views, np.random.default_rng(0))
    msg = LabelDetections(sender="base", stamp=0.0, width=CAM.width, height=CAM.height, pan=0.0, tilt=tilt,
                          hfov=math.radians(L.CAMERA_HFOV_DEG), detections=tuple(det))
    out = []

    class Ctx:
        robot = "r1"

        def publish(self, topic, model, **kw):
            out.append((topic, kw))

    v = Vision()
    v.on_message(Ctx(), "base/labels", "base", msg, None)
    v.on_message(Ctx(), "base/labels", "base", msg, None)
    sights = [kw["sightings"] for t, kw in out if t == "sightings"]
    assert sights[0] == () and len(sights[1]) == 1       # confirmed on the second frame (confirmations 2)
    s = sights[1][0]
    assert s.code == 7 and 0.5 * (s.distance.lo[-1] + s.distance.hi[-1]) == pytest.approx(2.0, rel=0.02)
