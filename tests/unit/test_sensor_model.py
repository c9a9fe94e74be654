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
    assert d.skew == pytest.approx(v.skew, abs=0.01)
    # turned the other way: the other side is farther, the skew's sign turns too
    lm = Landmark(12, 2.5, 0.4, 1.0, None, math.pi - 0.3)
    img = CAM.render(0.0, 0.0, L.CAMERA_HEIGHT, 0.0, tilt, [lm], [], rng=np.random.default_rng(3))
    d = [d for d in D.detect(img) if d.code == 12][0]
    v = max(SM.label_views(CAM, 0.0, 0.0, L.CAMERA_HEIGHT, 0.0, tilt, [lm], []), key=lambda x: x.visible * x.cos_view)
    assert d.skew * v.skew > 0 and d.skew == pytest.approx(v.skew, abs=0.01)


def test_a_wall_in_front_hides_the_label_and_the_frame_edge_cuts_it():
    wall = Wall(1.0, -1.0, 1.0, 1.0, 1.0)
    views, _ = _view(2.0, occluders=[wall])
    assert views and views[0].visible < 0.05
    # turned so that the label sits at the frame's edge: partly out of the frame, not framed
    half = math.radians(L.CAMERA_HFOV_DEG) / 2
    views, _ = _view(2.0, yaw=half)
    assert views and not views[0].framed and views[0].visible < 0.8


SHAPE = (2, len(SM.VIS_EDGES) - 1, len(SM.HEIGHT_EDGES) - 1, len(SM.COS_EDGES) - 1)
NH = len(SM.HEIGHT_EDGES) - 1


def _data(seen, found, stick: float = 0.0, **noise) -> dict:
    nz = {"u": [[0.0, 0.1]] * NH, "top": [[0.1, 0.1]] * NH, "bottom": [[-0.1, 0.1]] * NH,
          "cos_bias": 0.0, "cos_sd": 0.01, "skew_bias": 0.0, "skew_sd": 0.001}
    nz.update(noise)
    return {"version": 1, "edges": {"height_px": list(SM.HEIGHT_EDGES), "cos_view": list(SM.COS_EDGES),
                                    "visible": list(SM.VIS_EDGES)},
            "seen": np.asarray(seen).ravel().tolist(), "found": np.asarray(found).ravel().tolist(), "noise": nz,
            "stick": stick}


def _model(p_found: float, stick: float = 0.0) -> SM.SensorModel:
    seen = np.full(SHAPE, 100)
    return SM.SensorModel(_data(seen, np.round(seen * p_found).astype(int), stick))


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


def test_a_sparse_cell_falls_back_to_the_table_without_the_angle_then_to_the_nearest_height():
    seen = np.zeros(SHAPE, int)
    found = np.zeros(SHAPE, int)
    seen[1, 5, 6, 0], found[1, 5, 6, 0] = 100, 20      # enough samples: its own rate
    seen[1, 5, 6, 1], found[1, 5, 6, 1] = 3, 3         # too few: the rate of its height over every angle (23 / 103)
    seen[1, 5, 3, 2], found[1, 5, 3, 2] = 40, 0        # far labels, never found
    seen[1, 5, 8, 2], found[1, 5, 8, 2] = 40, 40       # near ones, always found
    m = SM.SensorModel(_data(seen, found))
    assert m.p[1, 5, 6, 0] == pytest.approx(0.2)
    assert m.p[1, 5, 6, 1] == pytest.approx(23 / 103)
    # an empty height takes the nearest height with enough samples, never the average over all heights
    assert m.p[1, 5, 0, 4] == 0.0 and m.p[1, 5, 2, 0] == 0.0 and m.p[1, 5, 4, 1] == 0.0
    assert m.p[1, 5, 5, 0] == pytest.approx(23 / 103)
    assert m.p[1, 5, 7, 3] == pytest.approx(23 / 103)       # a tie between two heights: the farther labels' rate
    # a row with no height that has enough: 0
    assert np.all(m.p[0] == 0.0)


def test_a_sticky_model_keeps_a_sides_outcome_between_frames():
    views, _ = _view(2.0)
    for stick, lo, hi in ((1.0, 0, 0), (0.0, 300, 700)):
        m = _model(0.5, stick=stick)
        rng, last = np.random.default_rng(2), {}
        outcomes = [bool(m.detect(views, rng, last)) for _ in range(1000)]
        flips = sum(a != b for a, b in zip(outcomes, outcomes[1:]))
        assert lo <= flips <= hi, (stick, flips)
        assert len(last) == 1                      # only the sides of the last frame are kept


def test_a_bad_model_file_is_refused_naming_it(tmp_path):
    p = tmp_path / "m.json"
    good = _data(np.full(SHAPE, 10), np.full(SHAPE, 5))
    bad = [{"seen": [1], "found": [2], "noise": {}},                               # no version, no bins
           dict(good, edges=dict(good["edges"], visible=[0.0, 1.01])),             # other bins
           dict(good, found=[float("nan")] * len(good["found"])),                  # NaN counts
           dict(good, found=[11] * len(good["found"])),                            # more found than seen
           dict(good, noise=dict(good["noise"], cos_sd=-1.0)),                     # a negative spread
           dict(good, stick=1.5)]
    for data in bad:
        p.write_text(json.dumps(data))
        with pytest.raises(ValueError, match="m.json"):
            SM.SensorModel.load(str(p))
    p.write_text(json.dumps(good))
    assert SM.SensorModel.load(str(p)).p.max() == pytest.approx(0.5)
    with pytest.raises(ValueError, match="nothing.json"):
        SM.SensorModel.load(str(tmp_path / "nothing.json"))


def test_the_half_resolution_raster_matches_the_renderers_visibility():
    rng = np.random.default_rng(4)
    worst = 0.0
    for _ in range(40):
        lms = [Landmark(int(c), float(rng.uniform(1.0, 4.0)), float(rng.uniform(-1.5, 1.5)), 1.0, None,
                        float(rng.uniform(-math.pi, math.pi))) for c in rng.choice(np.arange(1, 31), 3, replace=False)]
        walls = [Wall(float(rng.uniform(0.5, 2.0)), -0.5, float(rng.uniform(0.5, 2.0)), 0.5, 0.6)]
        vis: dict = {}
        CAM.render(0.0, 0.0, L.CAMERA_HEIGHT, 0.0, 0.0, lms, walls, rng=np.random.default_rng(0), visibility=vis)
        for sub in (1, 2):
            best: dict[int, tuple[float, float]] = {}
            for lm, _code, _s, _q, uv, frac, _g in CAM.labels_in_view(0.0, 0.0, L.CAMERA_HEIGHT, 0.0, 0.0, lms,
                                                                        walls, sub=sub):
                area = 0.5 * abs(float(np.dot(uv[:, 0], np.roll(uv[:, 1], 1)) - np.dot(uv[:, 1], np.roll(uv[:, 0], 1))))
                if lm not in best or area > best[lm][0]:
                    best[lm] = (area, frac)
            for lm, (_a, frac) in best.items():
                if sub == 1:
                    assert frac == pytest.approx(vis[lm], abs=1e-9)     # the renderer's own count
                else:
                    worst = max(worst, abs(frac - vis[lm]))
    assert worst < 0.08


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
