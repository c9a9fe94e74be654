"""A real camera: frames' intrinsics on the wire, calibration files (OpenCV
and ROS), undistortion before detection, ``qnav calibrate`` from chessboard
views and ``qnav detect`` on image files."""
from __future__ import annotations

import json
import math

import cv2
import numpy as np
import pytest

from schemas import label as L
from schemas.messages import CameraFrameHeader
from services.runtime.errors import QnavError
from services.tools.calibrate import calibrate
from services.vision import detector as D
from services.vision.calibration import Calibration, CalibrationError, Rectifier, load_calibration, save_calibration
from sim.camera import Camera, Landmark, lens_distort, photograph, sensor_noise

# a webcam-like lens: 1280 x 720, 68 degrees, barrel distortion, principal point off centre
W, H = 1280, 720
KM = np.array([[950.0, 0, 652.3], [0, 947.0, 351.8], [0, 0, 1]])
DIST = np.array([-0.31, 0.12, 0.0008, -0.0005, -0.02])
K_REAL = L.CameraIntrinsics.from_matrix(W, H, 950.0, 947.0, 652.3, 351.8)


def label_sheet(code: int, ppm: float = 4000.0) -> np.ndarray:
    t = np.full((round(L.SHEET_H_M * ppm), round(L.SHEET_W_M * ppm)), 255, np.uint8)
    for x0, y0, x1, y1 in L.black_rects(code):
        t[round(y0 * ppm):round(y1 * ppm), round(x0 * ppm):round(x1 * ppm)] = 0
    return t


# ------------------------------------------------------------ the wire
def test_a_frame_without_intrinsics_is_the_simulated_camera_exactly():
    h = CameraFrameHeader(stamp=0, sender="base", width=640, height=480, pan=0, tilt=0,
                          hfov=math.radians(L.CAMERA_HFOV_DEG))
    K, K0 = h.intrinsics(), L.CameraIntrinsics()
    assert (K.fx, K.fy, K.cx, K.cy) == (K0.fx, K0.fy, K0.cx, K0.cy)
    assert D.pixel_ray(K, 100.0, 50.0, 0.1) == D.pixel_ray(K0, 100.0, 50.0, 0.1)


def test_a_frame_s_intrinsics_are_all_given_or_none():
    base = dict(stamp=0, sender="camera", width=W, height=H, pan=0, tilt=0, hfov=1.2)
    h = CameraFrameHeader(**base, fx=950.0, fy=947.0, cx=652.3, cy=351.8)
    K = h.intrinsics()
    assert (K.fx, K.fy, K.cx, K.cy) == (950.0, 947.0, 652.3, 351.8)
    for bad in (dict(fx=950.0), dict(fx=950.0, fy=947.0, cx=1.0), dict(fx=-1.0, fy=1.0, cx=1.0, cy=1.0)):
        with pytest.raises(ValueError):
            CameraFrameHeader(**base, **bad)


def test_distances_follow_the_frame_s_focal_length_and_non_square_pixels():
    cam = Camera()
    img = cam.render(0, 0, 0.4, 0.0, 0.0, [Landmark(12, 2.0, 0.2, 1.0, None, math.pi)], (), np.random.default_rng(1))
    det = D.detect(img)[0]
    K0 = cam.intrinsics
    d0 = D.label_distance(K0, det, 0.0)
    K1 = L.CameraIntrinsics.from_matrix(640, 480, K0.fx * 1.1, K0.fy * 1.1, K0.cx, K0.cy)
    assert D.label_distance(K1, det, 0.0) == pytest.approx(1.1 * d0, rel=2e-3)   # (the bearing changes a little too)
    K2 = L.CameraIntrinsics.from_matrix(640, 480, K0.fx, K0.fy * 1.2, K0.cx, K0.cy)   # taller pixels
    assert D.label_distance(K2, det, 0.0) == pytest.approx(1.2 * d0, rel=2e-3)


# ------------------------------------------------------------ files
def test_calibration_files_round_trip_in_both_formats(tmp_path):
    cal = Calibration(W, H, KM, DIST, name="webcam", rms_px=0.21)
    for fmt, name in (("opencv", "cam.yaml"), ("ros", "camera_info.yaml")):
        path = tmp_path / name
        assert save_calibration(cal, path) == fmt
        back = load_calibration(path)
        assert (back.width, back.height, back.model) == (W, H, "plumb_bob")
        assert np.allclose(back.K, KM) and np.allclose(back.D, DIST)
    assert "!!opencv-matrix" in (tmp_path / "cam.yaml").read_text()
    assert "projection_matrix" in (tmp_path / "camera_info.yaml").read_text()


def test_a_ros_camera_info_file_as_camera_calibration_writes_it(tmp_path):
    p = tmp_path / "ost.yaml"
    p.write_text("""image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [600.5, 0, 318.2, 0, 601.1, 242.7, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [-0.2, 0.05, 0, 0, 0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1, 0, 0, 0, 1, 0, 0, 0, 1]
projection_matrix:
  rows: 3
  cols: 4
  data: [560.0, 0, 320.5, 0, 0, 575.0, 240.2, 0, 0, 0, 1, 0]
""")
    cal = load_calibration(p)
    assert cal.name == "narrow_stereo" and cal.K[0, 0] == 600.5
    K = Rectifier(cal).intrinsics()            # the rectified camera is the projection matrix
    assert (K.fx, K.fy, K.cx, K.cy) == (560.0, 575.0, 320.5, 240.2)


@pytest.mark.parametrize("text, why", [
    ("image_width: 640\n", "missing 'image_height'"),
    ("image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [1, 2]}\n"
     "distortion_coefficients: {data: []}\n", "2 numbers for 3 x 3"),
    ("image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [0, 0, 1, 0, 5, 1, 0, 0, 1]}\n"
     "distortion_coefficients: {data: []}\n", "fx, fy > 0"),
    ("image_width: 640\nimage_height: 480\ncamera_matrix: {rows: 3, cols: 3, data: [5, 0, 1, 0, 5, 1, 0, 0, 1]}\n"
     "distortion_model: weird\ndistortion_coefficients: {data: []}\n", "'weird'"),
    ("[1, 2\n", "not YAML"),
    ("%YAML:1.0\n---\nimage_width: 640\n", "image_height"),
])
def test_a_bad_calibration_file_is_one_clear_error(tmp_path, text, why):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(CalibrationError, match=why.replace("(", r"\(").replace(")", r"\)")):
        load_calibration(p)
    with pytest.raises(CalibrationError, match="(?i)no such file"):
        load_calibration(tmp_path / "none.yaml")


# ------------------------------------------------------------ undistorting
def test_undistorting_with_the_calibration_gives_true_distances_where_the_raw_lens_does_not():
    rng = np.random.default_rng(3)
    cal = Calibration(W, H, KM, DIST)
    rect = Rectifier(cal)
    Kr = rect.intrinsics()
    raw_err, cal_err = [], []
    for i in range(6):
        d = 1.2 + 0.3 * i
        side = 0.38 * d if i % 2 else -0.38 * d          # towards the image's edges, where distortion is strongest
        img = photograph(label_sheet(5 + i), 0.297, 0.21, (d, side, 0.4), math.pi, (0, 0, 0.4, 0.0, 0.0), K_REAL)
        img = sensor_noise(lens_distort(img, K_REAL, DIST), 3.0, rng)
        truth = math.hypot(d, side)
        raw = D.sightings(D.detect(img), K_REAL, 0.0, 0.0, rp=D.RangeParams(to_box_centre=False))
        fixed = D.sightings(D.detect(rect.rectify(img)), Kr, 0.0, 0.0, rp=D.RangeParams(to_box_centre=False))
        assert [s.code for s in fixed] == [5 + i]
        h_true = math.atan2(side, d)
        assert fixed[0].heading_rad == pytest.approx(h_true, abs=math.radians(0.5))
        cal_err.append(abs(fixed[0].range_m - truth) / truth)
        raw_err.extend(abs(s.range_m - truth) / truth for s in raw)
    assert max(cal_err) < 0.015, cal_err
    assert not raw_err or max(raw_err) > 2 * max(cal_err)


# ------------------------------------------------------------ calibrating
def chessboard(cols: int, rows: int, px: int = 60) -> np.ndarray:
    """A board of (cols + 1) x (rows + 1) squares with a white border of one square."""
    yy, xx = np.mgrid[0:(rows + 3) * px, 0:(cols + 3) * px] // px
    img = np.where((xx + yy) % 2 == 0, 0, 255).astype(np.uint8)
    img[:px], img[-px:], img[:, :px], img[:, -px:] = 255, 255, 255, 255
    return img


def board_views(tmp_path, n: int = 12) -> list[str]:
    rng = np.random.default_rng(5)
    sq = 0.03
    tex = chessboard(9, 6)
    bw, bh = tex.shape[1] / 60 * sq, tex.shape[0] / 60 * sq
    paths = []
    for i in range(n):
        d = rng.uniform(0.6, 1.1)
        cx, cy = -d, rng.uniform(-0.25, 0.25)
        yaw = rng.uniform(-0.25, 0.25)
        facing = math.pi + rng.uniform(-0.6, 0.6)
        tilt = rng.uniform(-0.25, 0.25)
        img = photograph(tex, bw, bh, (0.0, 0.0, 0.4 + rng.uniform(-0.1, 0.1)), facing, (cx, cy, 0.4, yaw, tilt),
                         K_REAL, np.full((H, W), 150, np.uint8), paper=230, ink=25)
        img = sensor_noise(lens_distort(img, K_REAL, DIST), 2.0, rng)
        p = tmp_path / f"board_{i:02d}.png"
        cv2.imwrite(str(p), img)
        paths.append(str(p))
    return paths


def test_calibrate_refuses_too_few_boards(tmp_path):
    paths = board_views(tmp_path, n=3)
    with pytest.raises(QnavError, match="at least 5"):
        calibrate(paths, (9, 6), 0.03)


def test_qnav_calibrate_recovers_the_lens_and_qnav_detect_then_reads_a_photo(tmp_path, capsys):
    from services.cli import main

    board_views(tmp_path)
    yaml_path = tmp_path / "camera_info.yaml"
    assert main(["calibrate", str(tmp_path), "--board", "9x6", "--square", "0.03", "--out", str(yaml_path),
                 "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["format"] == "ros" and rep["used"] >= 10 and rep["rms_px"] < 0.5
    cal = load_calibration(yaml_path)
    assert cal.K[0, 0] == pytest.approx(950.0, rel=0.01) and cal.K[1, 1] == pytest.approx(947.0, rel=0.01)
    assert cal.K[0, 2] == pytest.approx(652.3, abs=6) and cal.K[1, 2] == pytest.approx(351.8, abs=6)
    assert cal.D[0] == pytest.approx(DIST[0], abs=0.04)
    # the fitted lens undistorts like the true one where the boards were seen: within a pixel, once the
    # principal point's few pixels of error (a shift of the whole image) are taken out
    pts = np.array([[[x, y]] for x in (160.0, 640.0, 1120.0) for y in (90.0, 360.0, 630.0)])
    err = cv2.undistortPoints(pts, KM, DIST, P=KM) - cv2.undistortPoints(pts, cal.K, cal.D, P=KM)
    assert np.abs(err - err.mean(axis=0)).max() < 1.0
    # a photo of a label 2.2 m away, 0.5 m to the right, seen through the lens
    img = photograph(label_sheet(27), 0.297, 0.21, (2.2, -0.5, 0.35), math.pi - 0.3, (0, 0, 0.4, 0.0, 0.0), K_REAL,
                     np.full((H, W), 120, np.uint8))
    photo = tmp_path / "photo.jpg"
    cv2.imwrite(str(photo), lens_distort(img, K_REAL, DIST), [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert main(["detect", str(photo), "--calibration", str(yaml_path), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["calibrated"] and [r["code"] for r in out["labels"]] == [27]
    r = out["labels"][0]
    assert r["label_distance_m"] == pytest.approx(math.hypot(2.2, 0.5), rel=0.02)
    # the box's centre, 0.15 m behind the label along its normal
    bx, by = 2.2 - 0.15 * math.cos(math.pi - 0.3), -0.5 - 0.15 * math.sin(math.pi - 0.3)
    assert r["distance_m"] == pytest.approx(math.hypot(bx, by), rel=0.03)
    h = math.degrees(math.atan2(by, bx))
    assert r["heading_deg"] == pytest.approx(h, abs=1.5)       # (the box's side from a nearly head-on view)
    assert r["heading_support_deg"][0] < h < r["heading_support_deg"][1]
    assert r["distance_support_m"][0] < r["distance_m"] < r["distance_support_m"][1]
    # text output, and a file that is not an image
    bad = tmp_path / "notes.txt"
    bad.write_text("hello")
    assert main(["detect", str(photo), str(bad), "--calibration", str(yaml_path)]) == 2
    cap = capsys.readouterr()
    assert "code 27" in cap.out and "not an image" in cap.err


# ------------------------------------------------------------ the camera driver
class _Ctx:
    """What CameraDriver.on_tick needs of a context: publish."""

    def __init__(self) -> None:
        self.sent = []

    def publish(self, topic, model, payload=None, **fields):
        msg = model(stamp=0.0, sender="base", **fields)
        self.sent.append((topic, msg, payload))
        return msg


def test_the_camera_driver_publishes_undistorted_frames_with_their_intrinsics(tmp_path):
    from services.tools.camera import CameraDriver, ImagesSource

    img = photograph(label_sheet(9), 0.297, 0.21, (1.6, 0.3, 0.4), math.pi, (0, 0, 0.4, 0.0, 0.0), K_REAL)
    cv2.imwrite(str(tmp_path / "a.png"), lens_distort(img, K_REAL, DIST))
    (tmp_path / "b.txt").write_text("not an image")
    ended = []
    cal = Calibration(W, H, KM, DIST)
    drv = CameraDriver(ImagesSource(str(tmp_path)), cal, rate_hz=5.0, on_end=lambda: ended.append(1))
    assert drv.period == pytest.approx(0.2)
    ctx = _Ctx()
    drv.on_tick(ctx)
    (t1, hdr, payload), (t2, state, _) = ctx.sent
    assert (t1, t2) == ("frame", "camera_state")
    Kr = Rectifier(cal).intrinsics()
    assert (hdr.width, hdr.height) == (W, H) and (hdr.fx, hdr.fy, hdr.cx, hdr.cy) == (Kr.fx, Kr.fy, Kr.cx, Kr.cy)
    frame = np.frombuffer(payload, np.uint8).reshape(H, W)
    s = D.sightings(D.detect(frame), hdr.intrinsics(), hdr.pan, hdr.tilt, rp=D.RangeParams(to_box_centre=False))
    assert [x.code for x in s] == [9] and s[0].range_m == pytest.approx(math.hypot(1.6, 0.3), rel=0.015)
    drv.on_tick(ctx)                               # the folder is done: the driver ends
    assert ended == [1] and len(ctx.sent) == 2 and drv.frames == 1


def test_without_a_calibration_the_driver_still_says_its_intrinsics_from_the_field_of_view(tmp_path):
    from services.tools.camera import CameraDriver, CameraParams, ImagesSource

    cv2.imwrite(str(tmp_path / "a.png"), np.full((300, 400), 128, np.uint8))
    drv = CameraDriver(ImagesSource(str(tmp_path)), None, params=CameraParams(hfov_deg=60.0, tilt_deg=-10.0))
    ctx = _Ctx()
    drv.on_tick(ctx)
    hdr = ctx.sent[0][1]
    assert hdr.fx == pytest.approx(200.0 / math.tan(math.radians(30.0))) and hdr.cx == pytest.approx(199.5)
    assert hdr.tilt == pytest.approx(math.radians(-10.0))
    with pytest.raises(QnavError, match="no such folder"):
        ImagesSource(str(tmp_path / "none"))


# ------------------------------------------------------------ Vision's real-camera mode
def test_the_robust_mode_only_adds_to_what_vision_reads_of_clean_frames():
    """The second chances run only where the first reading refused a label:
    every label of the simulator's clean frames is read with them too, with
    the same code at the same place; only the bars' ends move a little (the
    robust mode puts them half way between the bar's middle and the margin)."""
    from services.lab.bench_vision import random_view

    cam = Camera()
    rng = np.random.default_rng(8)
    n = 0
    for k in range(40):
        view = random_view(rng)
        img = cam.render(*view.cam, view.landmarks, view.occluders, np.random.default_rng(k), light=view.light)
        plain = D.detect(img)
        robust = D.detect(img, D.DetectorParams(robust=True))
        for d in plain:
            same = [r for r in robust if r.code == d.code and abs(r.u - d.u) < 1.0 and abs(r.v - d.v) < 1.0]
            sheet_right = d.bars_u[1] + (L.SHEET_W_M - L.QUIET_LEFT_M - L.BARS_W_M) / L.MODULE_M * d.bar_width_px
            if sheet_right > L.IMAGE_W - 3:
                continue          # the robust mode wants the sheet's right quiet zone in the frame whole
            assert len(same) == 1, (k, d)
            assert not same[0].local_levels
            assert same[0].bar_height_px == pytest.approx(d.bar_height_px, rel=0.04, abs=0.3)
            n += 1
    assert n >= 30


def test_a_highlight_on_the_label_is_read_in_robust_mode_and_widens_the_distance():
    from sim.camera import glare

    cam = Camera()
    img = cam.render(0, 0, 0.4, 0.0, 0.0, [Landmark(22, 1.6, 0.0, 1.0, None, math.pi)], (), np.random.default_rng(2))
    det0 = D.detect(img)[0]
    hot = glare(img, det0.u - 25, det0.v - 5, 16.0, 150.0)           # over the first bars
    assert D.detect(hot) == []
    dets = D.detect(hot, D.DetectorParams(robust=True))
    assert [d.code for d in dets] == [22] and dets[0].local_levels
    rp = D.RangeParams(quality_spread=True)
    plain = D.sighting(det0, cam.intrinsics, 0.0, 0.0, rp=D.RangeParams())
    clean = D.sighting(det0, cam.intrinsics, 0.0, 0.0, rp=rp)
    worse = D.sighting(dets[0], cam.intrinsics, 0.0, 0.0, rp=rp)
    w = lambda s: s.distance.support[1] - s.distance.support[0]
    assert w(plain) <= w(clean) < w(worse)
    assert worse.distance.contains(1.6 + 0.15)


def test_vision_reads_a_real_camera_s_frames_in_robust_mode():
    from services.vision import Vision

    v = Vision()
    assert v.p.robust == "auto"
    cam = Camera()
    img = cam.render(0, 0, 0.4, 0.0, 0.0, [Landmark(22, 1.6, 0.0, 1.0, None, math.pi)], (), np.random.default_rng(2))
    det0 = D.detect(img)[0]
    from sim.camera import glare
    hot = glare(img, det0.u - 25, det0.v - 5, 16.0, 150.0)
    K0 = cam.intrinsics
    sent = []

    class Ctx:
        robot = "r1"

        def publish(self, topic, model, payload=None, **f):
            sent.append((topic, f))

        def reject(self, *a):
            raise AssertionError(a)

    base = dict(stamp=0.0, sender="base", width=640, height=480, pan=0.0, tilt=0.0, hfov=math.radians(45.0))
    sim_hdr = CameraFrameHeader(**base)
    real_hdr = CameraFrameHeader(**base, fx=K0.fx, fy=K0.fy, cx=K0.cx, cy=K0.cy)
    for hdr in (sim_hdr, sim_hdr, real_hdr, real_hdr):
        v.on_frame(Ctx(), hdr, hot.tobytes())
    codes = [[s.code for s in f["sightings"]] for _, f in sent]
    assert codes[1] == [] and codes[3] == [22]      # the simulator's frames as before; the real camera's read


def test_the_degraded_camera_is_the_simulated_one_through_a_real_camera_s_defects():
    from sim.camera import DegradedCamera

    lm = [Landmark(14, 1.8, 0.1, 1.0, None, math.pi)]
    clean = Camera(world_seed=3).render(0, 0, 0.4, 0.0, 0.0, lm, (), np.random.default_rng(5))
    cam = DegradedCamera(world_seed=3, seed=1)
    worse = cam.render(0, 0, 0.4, 0.0, 0.0, lm, (), np.random.default_rng(5))
    assert worse.shape == clean.shape and np.abs(worse.astype(int) - clean).mean() > 2.0
    vis: dict = {}
    assert np.array_equal(cam.render(0, 0, 0.4, 0.0, 0.0, lm, (), np.random.default_rng(5), visibility=vis), clean)
    s = D.sightings(D.detect(worse, D.DetectorParams(robust=True)), cam.intrinsics, 0.0, 0.0)
    assert [x.code for x in s] == [14] and s[0].range_m == pytest.approx(1.8, rel=0.03)   # the box centre


def test_the_realistic_bench_takes_a_seed_and_a_frame_count(capsys):
    """``--seed`` and ``--frames`` choose the realistic bench's frames (a
    second seed checks what was tuned on the first); without ``--realistic``
    they are a one-line error."""
    import json

    from services.cli import main

    assert main(["bench", "vision", "--realistic", "--seed", "21", "--frames", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)["vision-realistic"]
    assert res["frames"] == 2 * 13 + 4 and res["conditions"]["no_label"]["frames"] == 4
    assert main(["bench", "vision", "--seed", "21"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--realistic" in err


def test_the_realistic_bench_sums_several_seeds(capsys):
    """``--seeds A-B`` (or a list) runs each seed and sums the figures: the
    labels and hits of all of them, the false identifications of all their
    frames, each seed's own result kept; a range going down is an error."""
    import json

    from services.cli import main
    from services.lab.bench_vision import run_realistic

    assert main(["bench", "vision", "--realistic", "--seeds", "20-21", "--frames", "2", "--json"]) == 0
    res = json.loads(capsys.readouterr().out)["vision-realistic"]
    assert res["seeds"] == [20, 21] and res["frames"] == 2 * (2 * 13 + 4)
    one = {s: run_realistic(seed=s, n=2, conditions=("clean",))["conditions"]["clean"] for s in (20, 21)}
    clean = res["conditions"]["clean"]
    assert clean["in_range_labels"] == sum(f["in_range_labels"] for f in one.values())
    hits = sum(round(f["detection_rate_in_range"] * f["in_range_labels"]) for f in one.values() if f["in_range_labels"])
    assert clean["detection_rate_in_range"] == pytest.approx(hits / clean["in_range_labels"], abs=1e-4)
    timeless = lambda f: {k: v for k, v in f.items() if k != "frame_ms_median"}
    assert timeless(res["per_seed"]["21"]["conditions"]["clean"]) == timeless(one[21])
    with pytest.raises(SystemExit) as e:
        main(["bench", "vision", "--realistic", "--seeds", "5-2"])
    assert e.value.code == 2 and "a range goes up" in capsys.readouterr().err


def test_a_grey_wall_across_the_code_column_is_never_read_as_another_code():
    """Something grey in front of the code column and the quiet zone beside it
    (lit like paper on one side, darker on the other) looks like a highlight
    falling off across the sheet; the robust mode must refuse it, not read
    its squares as white or black ones.  Code 27 (11011): a wall over the
    lower four squares, at greys from near the ink to three quarters of the
    paper's (the plain mode reads 16 through one at 0.75 of it; the robust
    mode wants a white square at least 0.8 of the way from the bars' ink to
    their paper)."""
    from sim.camera import glare

    cam = Camera()
    img = cam.render(0, 0, 0.4, 0.0, 0.0, [Landmark(27, 1.3, 0.0, 1.0, None, math.pi)], (), np.random.default_rng(3))
    det = D.detect(img)[0]
    m = det.bar_width_px
    x0 = int(det.bars_u[1] + 0.6 * m)                 # from the gap before the code to past the sheet
    y0 = int(det.top_v + 0.2 * det.bar_height_px)
    paper = float(np.median(img[int(det.v), int(det.bars_u[1] + 0.5 * m)]))
    seen = set()
    for f in np.linspace(0.25, 0.75, 6):
        for g in (0.0, 60.0):
            wall = img.copy()
            wall[y0:int(det.bottom_v + 0.4 * det.bar_height_px), x0:] = int(f * paper)
            if g:
                wall = glare(wall, det.bars_u[1], det.v, 20.0, g)
            seen |= {d.code for d in D.detect(wall, D.DetectorParams(robust=True))}
    assert seen <= {27}


def test_the_robust_mode_s_bar_ends_keep_the_distance_under_blur_wider_than_a_bar():
    """A small label smeared by 7 px of motion blur (its bars 4-5 px wide):
    the bars' mid-level lies inside the bars' ends, so they came out short
    and the distance long; the robust mode measures each end half way between
    the bar's middle and the margin."""
    from sim.camera import motion_blur

    cam = Camera()
    errs = {False: [], True: []}
    for k, d in enumerate((2.4, 2.6, 2.8)):
        img = cam.render(0, 0, 0.4, 0.0, 0.0, [Landmark(13, d, 0.0, 1.0, None, math.pi)], (),
                         np.random.default_rng(k))
        img = motion_blur(img, 7.0)
        for robust in (False, True):
            dets = D.detect(img, D.DetectorParams(robust=robust))
            s = D.sightings(dets, cam.intrinsics, 0.0, 0.0)
            assert [x.code for x in s] == [13]
            errs[robust].append(abs(s[0].range_m - d) / d)
    assert max(errs[True]) < 0.015
    assert max(errs[True]) < max(errs[False])


def test_a_small_highlight_on_a_black_square_is_never_read_as_a_white_one():
    """A highlight no wider than a code square, centred on one of its black
    squares, lights the square's middle as light as paper: one lost black
    square is another valid code (the standard has no check bits).  Code 27
    (11011), near enough that a square is 20 px: whatever the highlight's
    strength, the robust mode reads 27 or nothing, and reads 27 unlit."""
    from sim.camera import glare

    cam = Camera()
    img = cam.render(0, 0, 0.4, 0.0, 0.0, [Landmark(27, 1.2, 0.0, 1.0, None, math.pi)], (), np.random.default_rng(5))
    det = D.detect(img)[0]
    assert [d.code for d in D.detect(img, D.DetectorParams(robust=True))] == [27]
    cell = det.bar_height_px / L.CODE_BITS
    assert cell >= 15
    xc = det.bars_u[1] + (L.CODE_CENTRE_MODULES - 9.0) * det.bar_width_px
    seen = set()
    for square in (0, 1, 3, 4):                                  # the black ones
        vc = det.top_v + (square + 0.5) * cell
        for strength in (60.0, 100.0, 140.0, 180.0):
            for radius in (0.25 * cell, 0.4 * cell):
                hot = glare(img, xc, vc, radius, strength)
                seen |= {d.code for d in D.detect(hot, D.DetectorParams(robust=True))}
    assert seen <= {27}


def test_a_box_corner_over_the_code_and_its_sides_is_never_read_as_white_squares():
    """A grey box's corner in front of the lower code squares, the gap before
    them and the quiet zone after (so the code's own neighbours are the same
    grey) while the bars stand clear: its squares look like paper in a
    shadow to them, and read white gave another code.  Against the paper
    between the bars on the same rows they are darker: refused, at greys up
    to three quarters of the paper's, in light falling across the sheet too."""
    from sim.camera import uneven_light

    cam = Camera()
    img = cam.render(0, 0, 0.4, 0.0, 0.0, [Landmark(27, 1.5, 0.0, 1.0, None, math.pi)], (), np.random.default_rng(4))
    det = D.detect(img)[0]
    m = det.bar_width_px
    x0 = int(det.bars_u[1] + 0.4 * m)                 # between the fifth bar and the code, to past the sheet
    paper = float(np.median(img[int(det.v), int(det.bars_u[1] - 1.5 * m):int(det.bars_u[1] - 0.5 * m)]))
    seen = set()
    for top in (0.45, 0.65, 0.85):                     # hiding the lower 3, 2 or 1 squares
        y0 = int(det.top_v + top * det.bar_height_px)
        for f in (0.45, 0.6, 0.75):
            for angle in (None, 0.0, 180.0):
                box = img.copy()
                box[y0:int(det.bottom_v + 0.5 * det.bar_height_px), x0:] = int(f * paper)
                if angle is not None:
                    box = uneven_light(box, 1.2, 0.6, angle)
                seen |= {d.code for d in D.detect(box, D.DetectorParams(robust=True))}
    assert seen <= {27}


def test_a_highlight_on_the_bars_is_read_with_the_quiet_zones_judged_flat_fielded(monkeypatch):
    """A highlight on the bars lifts their ink and paper above the quiet
    zones beside them, so the bars' mid-level calls the quiet zones dark; in
    the flat-fielded frame they are light again, and the label is read.  A
    glare frame of the realistic bench (seed 4, frame 21, code 16): read
    with that second look, not without it."""
    from services.lab.bench_vision import run_realistic

    frames = {}
    run_realistic(seed=4, n=22, conditions=("glare",), hook=lambda c, k, img, *rest: frames.__setitem__(k, img))
    p = D.DetectorParams(robust=True)
    assert [d.code for d in D.detect(frames[21], p)] == [16]
    monkeypatch.setattr(D, "_flat_level", lambda *args: None)
    assert [d.code for d in D.detect(frames[21], p)] == []


def test_a_highlight_on_the_bars_and_code_is_read_in_the_ink_s_depth_below_the_paper():
    """A highlight lifts the ink and the paper under it alike: 255 minus a
    black top-hat along the rows takes it away, so the bars and squares read
    as on an evenly lit sheet (the robust mode's fourth look, ``tophat_px``).
    A glare frame of the realistic bench (seed 4, frame 67): read with the
    right code with that look, not without it.  What that look turns to
    paper (a grey box in front of the code squares) is judged on the frame
    itself: the box, wall and cut-short tests above fail without that."""
    from services.lab.bench_vision import run_realistic

    frames = {}
    run_realistic(seed=4, n=68, conditions=("glare",),
                  hook=lambda c, k, img, view, *rest: frames.__setitem__(k, (img, view)))
    img, view = frames[67]
    assert [d.code for d in D.detect(img, D.DetectorParams(robust=True))] == [view.landmarks[0].code]
    assert D.detect(img, D.DetectorParams(robust=True, tophat_px=0)) == []


def test_bars_cut_short_by_a_grey_box_in_front_are_not_read_squeezed():
    """The top of a grey box in front of the label's lower part: the bars and
    their gaps end on its edge, the margin below them is the box, and the
    code read between the bars' visible ends comes out squeezed (code 2,
    00010, read as 00001 = 1; 29 as 30).  Blurred, in dim light, the gaps
    are greyer than the paper, so a box nearly as light as the paper passed
    for the sheet's margin; against the gaps just inside the bars' ends it
    is darker.  Refused: boxes up to 0.72 of the paper's grey under blur up
    to 2.5 px, and one at 0.78 under blur up to 1.5 px (which the margins'
    test alone read squeezed).  Known limit: a box at 0.74-0.8 of the paper
    with the cut on a square's edge, blurred by 2 px or more, still reads
    squeezed."""
    from sim.camera import defocus

    cam = Camera()
    seen = set()
    for code in (2, 29, 17, 9):
        img = cam.render(0, 0, 0.4, 0.0, 0.0, [Landmark(code, 2.2, 0.0, 1.0, None, math.pi)], (),
                         np.random.default_rng(6), light=0.5)
        det = D.detect(img)[0]
        paper = float(np.median(img[int(det.v) - 2:int(det.v) + 3,
                                    int(det.bars_u[0] - 1.5 * det.bar_width_px):int(det.bars_u[0] - 0.5 * det.bar_width_px)]))
        for cut in (0.7, 0.8, 0.9):
            y0 = int(round(det.top_v + cut * det.bar_height_px))
            for f, sigmas in ((0.55, (1.5, 2.0, 2.5)), (0.65, (1.5, 2.0, 2.5)), (0.72, (1.5, 2.0, 2.5)),
                              (0.78, (1.0, 1.5))):
                for sigma in sigmas:
                    box = img.copy()
                    box[y0:, :] = int(f * paper)
                    seen |= {d.code for d in D.detect(defocus(box, sigma), D.DetectorParams(robust=True))} - {code}
    assert seen == set()


def test_a_highlight_on_a_black_square_read_at_one_threshold_is_checked_against_the_paper_beside_it():
    """A glare frame of the realistic bench (seed 202, frame 110): a
    highlight on the top square of 19 (10011) lifts it above the one
    threshold, which read 3 (00011).  Against the paper beside the column the
    light changes steeply there: the code is refused, and 19 is still read on
    the box's other side.  Without the cross-check, 3 was reported."""
    from services.lab.bench_vision import run_realistic

    frames = {}
    run_realistic(seed=202, n=111, conditions=("glare",),
                  hook=lambda c, k, img, view, *rest: frames.__setitem__(k, (img, view)) if k == 110 else None)
    img, view = frames[110]
    assert [lm.code for lm in view.landmarks] == [19]
    assert [d.code for d in D.detect(img, D.DetectorParams(robust=True))] == [19]
    assert {d.code for d in D.detect(img, D.DetectorParams(robust=True, cross_check=False))} == {3, 19}


def test_a_very_oblique_side_cut_short_by_a_box_in_front_is_not_read_squeezed(monkeypatch):
    """A JPEG frame of the realistic bench (seed 204, frame 44): the side of
    box 15 (01111) seen 73 degrees off its normal, its lower half behind a
    grey wall.  Its gaps, 2.4 px wide, are greyed by the blur, so the wall
    below them passed for the sheet's margin against them, and the part that
    shows read 7 (00111).  At the top the margin is far lighter than the
    gaps; at the bottom it is not: for a sheet seen more than 45 degrees off
    its normal (a box's other side) the two ends must be alike, and it is
    refused."""
    from services.lab.bench_vision import run_realistic

    frames = {}
    run_realistic(seed=204, n=45, conditions=("jpeg_30",),
                  hook=lambda c, k, img, view, *rest: frames.__setitem__(k, (img, view)) if k == 44 else None)
    img, view = frames[44]
    assert [lm.code for lm in view.landmarks] == [15]
    assert D.detect(img, D.DetectorParams(robust=True)) == []
    monkeypatch.setattr(D, "_ENDS_ALIKE", 10.0)
    assert [d.code for d in D.detect(img, D.DetectorParams(robust=True))] == [7]


def test_the_bench_s_lens_sees_beyond_the_pinhole_frame():
    """A barrel lens sees more than the pinhole frame it is simulated from:
    rendered wider (same focal length), the distorted frame's edges show
    what lies there.  Without the pad the last columns were repeated along
    the rows, which drew bars and code squares no lens shows (a false 16 at
    the right edge of a rectified frame)."""
    from services.lab.bench_vision import LENS_D, LENS_PAD
    from sim.camera import padded_camera

    cam = Camera()
    K = cam.intrinsics
    wide = padded_camera(cam, LENS_PAD)
    assert wide.fx == pytest.approx(cam.fx)
    assert (wide.cx, wide.cy) == pytest.approx((cam.cx + LENS_PAD, cam.cy + LENS_PAD))
    pin = np.full((K.height + 2 * LENS_PAD, K.width + 2 * LENS_PAD), 200, np.uint8)
    pin[:, K.width + LENS_PAD + 3::6] = 20          # stripes beyond the pinhole frame's right edge
    pin[:, K.width + LENS_PAD - 1] = 90             # and the frame's own last column grey
    out = lens_distort(pin, K, LENS_D, LENS_PAD)
    assert out.shape == (K.height, K.width)
    assert out[K.height // 2, -12:].min() < 120 and np.ptp(out[K.height // 2, -12:]) > 80   # the stripes show
    flat = lens_distort(pin[LENS_PAD:-LENS_PAD, LENS_PAD:-LENS_PAD], K, LENS_D)
    row = flat[K.height // 2, -12:]
    assert row.min() > 60 and (row == 90).sum() >= 8  # unpadded: the last column repeated, the stripes lost
    with pytest.raises(ValueError):
        lens_distort(pin, K, LENS_D)


def test_a_second_look_adds_labels_where_none_was_read_not_another_code_for_one(monkeypatch):
    """The robust mode's second looks add the labels the first reading did
    not find.  A second look's other code at the place of a label already
    read is a misreading of it (a realistic-bench glare frame, seed 7 frame
    198: the smoothed look read 3 on the very oblique side of box 6 that the
    frame read as 6), so it is not added; a label elsewhere is."""
    def det(code, u, v):
        return D.Detection(code=code, u=u, v=v, bar_height_px=60.0, bar_width_px=3.0, threshold_count=3,
                           bars_u=(u - 20.0, u + 7.0))

    looks = iter([[det(6, 100.0, 200.0)], [det(3, 102.0, 203.0), det(9, 300.0, 200.0)], [], []])
    monkeypatch.setattr(D, "_detect", lambda *args, **kw: next(looks))
    assert [d.code for d in D.detect(np.zeros((480, 640), np.uint8), D.DetectorParams(robust=True))] == [6, 9]
