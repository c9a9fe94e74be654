"""The Vision system: label detection on rendered frames, range and heading."""
import math

import cv2
import numpy as np
import pytest

from schemas import label as L
from services.core.fuzzy import wrap_angle
from services.vision import RangeParams, detect, sightings
from services.lab.bench_vision import run_bench
from services.vision.detector import DetectorParams, label_distance
from sim.camera import Camera, Landmark, Wall, box_walls, label_texture


@pytest.fixture(scope="module")
def cam():
    return Camera()


def view(cam, dist, bearing_in_view=0.0, pan=0.0, view_angle=0.0, scale=1.0, tilt=None, light=1.0, code=21,
         seed=0, occluders=(), label_z=None, extra=()):
    """The robot at the origin facing +x, the camera panned ``pan``; one
    landmark at ``dist`` (box centre), ``bearing_in_view`` off the optical
    axis, its nearest side ``view_angle`` off facing the camera."""
    b = pan + bearing_in_view
    x, y = dist * math.cos(b), dist * math.sin(b)
    lz = L.DEFAULT_LABEL_Z * scale if label_z is None else label_z
    lm = Landmark(code, x, y, scale, lz, math.atan2(-y, -x) + view_angle)
    if tilt is None:
        tilt = math.atan2(lz - L.CAMERA_HEIGHT, dist)
    img = cam.render(0.0, 0.0, L.CAMERA_HEIGHT, pan, tilt, [lm, *extra], list(occluders),
                     np.random.default_rng(seed), light=light)
    return img, tilt, wrap_angle(b)


def report(cam, img, pan, tilt, scale_of=lambda c: 1.0, rp=None):
    return sightings(detect(img), cam.intrinsics, pan, tilt, scale_of, rp)


@pytest.mark.parametrize("dist", [1.0, 1.6, 2.2, 2.9])
@pytest.mark.parametrize("pan_deg", [0.0, 70.0, -70.0, 145.0, -145.0])
def test_head_on_label_read_with_range_and_bearing(cam, dist, pan_deg):
    pan = math.radians(pan_deg)
    img, tilt, truth_b = view(cam, dist, math.radians(8.0), pan, seed=int(dist * 10 + abs(pan_deg)))
    s = report(cam, img, pan, tilt)
    assert [x.code for x in s] == [21]
    s = s[0]
    assert abs(s.range_m - dist) < 0.03 * dist
    assert abs(wrap_angle(s.heading_rad - truth_b)) < math.radians(1.0)
    # the heading is on the correct side: pan plus the angle in the image
    assert (s.heading_rad - pan) > 0
    assert s.distance.contains(dist) and s.heading.contains(truth_b)


@pytest.mark.parametrize("off_deg", [-18.0, -9.0, 9.0, 18.0])
def test_bearing_sign_in_image(cam, off_deg):
    img, tilt, truth_b = view(cam, 2.0, math.radians(off_deg), 0.0, view_angle=0.3)
    (s,) = report(cam, img, 0.0, tilt)
    assert math.copysign(1, s.heading_rad) == math.copysign(1, off_deg)
    assert abs(wrap_angle(s.heading_rad - truth_b)) < math.radians(1.5)


@pytest.mark.parametrize("tilt_deg", [-15.0, 0.0, 8.0])
def test_range_accounts_for_tilt(cam, tilt_deg):
    tilt = math.radians(tilt_deg)
    img, _, _ = view(cam, 1.5, 0.1, 0.0, tilt=tilt, seed=3)
    dets = detect(img)
    assert [d.code for d in dets] == [21]
    (s,) = sightings(dets, cam.intrinsics, 0.0, tilt)
    assert abs(s.range_m - 1.5) < 0.04
    # ignoring the tilt gives a worse estimate when the camera is tilted
    wrong = label_distance(cam.intrinsics, dets[0], 0.0)
    right = label_distance(cam.intrinsics, dets[0], tilt)
    if tilt_deg:
        assert abs(wrong - 1.35) > abs(right - 1.35)


@pytest.mark.parametrize("angle_deg", [20.0, -35.0, 44.0])
def test_oblique_views(cam, angle_deg):
    img, tilt, truth_b = view(cam, 2.0, -0.05, 0.0, view_angle=math.radians(angle_deg), seed=7)
    s = report(cam, img, 0.0, tilt)
    assert [x.code for x in s] == [21]
    assert abs(s[0].range_m - 2.0) < 0.08
    assert abs(wrap_angle(s[0].heading_rad - truth_b)) < math.radians(2.5)


def test_label_beyond_range_not_reported(cam):
    img, tilt, _ = view(cam, 3.6, 0.0)
    dets = detect(img)
    assert [d.code for d in dets] == [21]                 # it is read ...
    assert report(cam, img, 0.0, tilt) == []               # ... but not reported beyond 3 m
    assert [s.code for s in report(cam, img, 0.0, tilt, rp=RangeParams(max_range=4.0))] == [21]


def test_scale2_target_seen_at_7m_not_beyond_8m(cam):
    big = lambda c: 2.0 if c == 30 else 1.0
    img, tilt, truth_b = view(cam, 7.0, 0.05, 0.0, scale=2.0, code=30, view_angle=0.3, seed=2)
    s = report(cam, img, 0.0, tilt, big)
    assert [x.code for x in s] == [30]
    assert abs(s[0].range_m - 7.0) < 0.25
    assert abs(wrap_angle(s[0].heading_rad - truth_b)) < math.radians(1.0)
    # taken for a scale-1 label it would be at half the distance
    (half,) = report(cam, img, 0.0, tilt, rp=RangeParams(max_range=10.0))
    assert half.range_m == pytest.approx(s[0].range_m / 2, rel=0.1)
    img, tilt, _ = view(cam, 9.0, 0.0, 0.0, scale=2.0, code=30, seed=2)
    assert [d.code for d in detect(img)] == [30]
    assert report(cam, img, 0.0, tilt, big) == []


def test_fuzzy_spread_grows_with_distance(cam):
    widths = []
    for d in (0.8, 1.5, 2.5):
        img, tilt, _ = view(cam, d, 0.0)
        (s,) = report(cam, img, 0.0, tilt)
        widths.append((s.distance.width(0.0), s.heading.width(0.0)))
    assert widths[0][0] < widths[1][0] < widths[2][0]
    assert widths[0][1] < widths[1][1] < widths[2][1]


def test_dim_and_bright_light(cam):
    for light in (0.35, 1.4):
        img, tilt, _ = view(cam, 2.5, 0.1, light=light, view_angle=0.5, seed=11)
        assert [s.code for s in report(cam, img, 0.0, tilt)] == [21], light


def test_occluded_labels_not_detected(cam):
    wall = [Wall(1.2, -0.6, 1.2, 0.6, 0.6)]                 # fully in front
    img, _, _ = view(cam, 2.5, 0.0, occluders=wall, seed=1)
    assert detect(img) == []
    # a thin post that hides the code column only: the bars are there, no code
    from services.vision.detector import _candidates
    img, _, _ = view(cam, 2.5, 0.0, occluders=box_walls(1.5, -0.075, 0.03, 0.03, 0.6), seed=1)
    assert _candidates(img, DetectorParams()) is not None
    assert detect(img) == []
    img, _, _ = view(cam, 2.5, 0.0, seed=1)
    assert [d.code for d in detect(img)] == [21]
    # a low wall in front does not hide it
    img, _, _ = view(cam, 2.5, 0.0, occluders=[Wall(1.2, -0.6, 1.2, 0.6, 0.1)], tilt=0.0, seed=1)
    assert [d.code for d in detect(img)] == [21]


@pytest.mark.parametrize("code", [0, 31])
def test_invalid_codes_never_reported(cam, code):
    for d in (1.0, 2.0, 2.8):
        img, _, _ = view(cam, d, 0.05, code=code, seed=int(d * 10))
        assert detect(img) == []


def _paste(tex_rects, module_px=8, size=(480, 640), bg=170):
    """A synthetic label-like pattern: black rectangles (in modules) on white paper on grey."""
    img = np.full(size, bg, np.uint8)
    x0, y0 = 200, 150
    cv2.rectangle(img, (x0 - 2 * module_px, y0 - 2 * module_px), (x0 + 16 * module_px, y0 + 10 * module_px), 225, -1)
    for (a, b, c, d) in tex_rects:
        cv2.rectangle(img, (x0 + int(a * module_px), y0 + int(b * module_px)),
                      (x0 + int(c * module_px) - 1, y0 + int(d * module_px) - 1), 25, -1)
    img = cv2.GaussianBlur(img, (5, 5), 0.8)
    noise = np.random.default_rng(0).normal(0, 3, size)
    return np.clip(img + noise, 0, 255).astype(np.uint8)


def _label_rects(code, widths=(1, 1, 1, 1, 1), n_bars=5):
    h = L.BAR_HEIGHT_MODULES
    rects, x = [], 0.0
    for i in range(n_bars):
        w = widths[i] if i < len(widths) else 1
        rects.append((x, 0, x + w, h))
        x += w + 1
    xc = x + (L.CODE_GAP_M / L.MODULE_M) - 1
    cw = L.CODE_SQUARE_M / L.MODULE_M
    for i, bit in enumerate(L.code_bits(code)):
        if bit:
            rects.append((xc, i * h / 5, xc + cw, (i + 1) * h / 5))
    return rects


def test_pattern_test_is_faithful():
    # the synthetic label itself is read ...
    assert [d.code for d in detect(_paste(_label_rects(21)))] == [21]
    # ... but not with one bar twice as wide, nor with four or six bars
    assert detect(_paste(_label_rects(21, widths=(1, 1, 2, 1, 1)))) == []
    assert detect(_paste(_label_rects(21, n_bars=4))) == []
    assert detect(_paste(_label_rects(21, n_bars=6))) == []
    # a radiator: twelve equal fins
    fins = [(2 * i, 0, 2 * i + 1, L.BAR_HEIGHT_MODULES) for i in range(12)]
    assert detect(_paste(fins)) == []


def test_code_read_from_a_printed_texture():
    # the renderer's texture pasted flat, every valid code
    for code in range(1, 31):
        t = label_texture(code, 3)          # 500 texels per metre: module 11 px
        img = np.full((480, 640), 120, np.uint8)
        img[100:100 + t.shape[0], 150:150 + t.shape[1]] = (t.astype(np.int32) * 200 // 255 + 20).astype(np.uint8)
        img = cv2.GaussianBlur(img, (3, 3), 0.7)
        assert [d.code for d in detect(img)] == [code]


def test_two_labels_in_one_frame(cam):
    extra = [Landmark(7, 2.2, -0.5, 1.0, None, 0.2)]
    img, tilt, _ = view(cam, 1.8, 0.15, extra=extra, seed=4)
    assert sorted(s.code for s in report(cam, img, 0.0, tilt)) == [7, 21]


def test_no_false_ids_over_random_frames():
    r = run_bench(n=200, seed=12)
    assert r["false_ids"] == 0, r["false_id_examples"]
    assert r["detection_rate_in_range"] >= 0.95
    assert r["distance_error_median_m"] < 0.05
    assert r["heading_error_median_deg"] < 1.0
    for key in ("frame_ms_median", "render_ms_median", "by_distance", "by_view_angle"):
        assert key in r


def test_no_false_ids_under_harsh_conditions():
    # a worse camera: more noise and blur, dim light
    from services.lab import bench_vision as bench
    cam = Camera(noise_sigma=7.0, blur_sigma=(0.9, 1.4))
    rng = np.random.default_rng(99)
    K = cam.intrinsics
    for k in range(120):
        v = bench.random_view(rng)
        img = cam.render(*v.cam, v.landmarks, v.occluders, np.random.default_rng(k), light=0.35 + 0.3 * rng.random())
        codes = {lm.code for lm in v.landmarks if L.valid_code(lm.code)}
        scales = {lm.code: lm.scale for lm in v.landmarks}
        for s in sightings(detect(img), K, v.pan, v.cam[4], lambda c, sc=scales: sc.get(c, 1.0)):
            assert s.code in codes


def test_detector_params_validated_input():
    with pytest.raises(ValueError):
        detect(np.zeros((10, 10, 3), np.uint8))
    assert detect(np.zeros((480, 640), np.uint8)) == []
    assert detect(np.full((480, 640), 255, np.uint8), DetectorParams(thresholds=(128,))) == []


def test_confirmer_needs_repeated_consistent_sightings(cam):
    from services.vision import Confirmer
    img, tilt, _ = view(cam, 2.0, 0.1, seed=1)
    (s,) = report(cam, img, 0.0, tilt)
    c = Confirmer(required=2, window=3)
    assert c.update([s]) == []              # once is not enough
    assert c.update([s]) == [s]             # twice in the window
    c.update([])
    c.update([])
    assert c.update([s]) == []              # the earlier ones left the window
    # the same code somewhere else does not confirm it
    import dataclasses
    moved = dataclasses.replace(s, heading_rad=s.heading_rad + 0.5)
    c.reset()
    c.update([s])
    assert c.update([moved]) == []
    with pytest.raises(ValueError):
        Confirmer(required=4, window=3)


def test_label_cut_by_a_low_wall_is_never_misread(cam):
    # a wall just in front of the camera hides the lower part of the label:
    # the code read on what is left would be wrong (25 for 22, 29 for 26,
    # 24 for 19, 28 for 25 without the paper-margin test), so it must not be read
    for code in (22, 26, 19, 25):
        for wall_h in (0.33, 0.35, 0.37):
            for wall_d in (0.3, 0.45):
                for va in (-0.4, 0.8):
                    occ = [Wall(wall_d, -1.0, wall_d, 1.0, wall_h)]
                    img, _, _ = view(cam, 1.0, 0.05, code=code, view_angle=va, occluders=occ, tilt=-0.17,
                                        light=1.1, seed=3)
                    assert {d.code for d in detect(img)} <= {code}, (code, wall_h, wall_d, va)
