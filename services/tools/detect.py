"""``qnav detect IMAGE...``: Vision on image files, as AprilTag's detector CLI.

Each image is read as grayscale, undistorted with the calibration when one
is given (``--calibration``, OpenCV or ROS YAML), and Vision's detector
(:mod:`services.vision.detector`) runs on it.  For every label found it
prints the code, the horizontal distance from the camera to the label
(from the printed bar height, ``--scale``), the distance and heading of the
landmark box's centre as Vision reports them (with their fuzzy supports),
where the label is in the image and how obliquely it is seen.  Without a
calibration the focal length comes from ``--hfov`` (default the simulated
camera's 45 degrees), which makes distances only as good as that guess.
"""
from __future__ import annotations

import json
import math
import os
import sys

import cv2
import numpy as np

from schemas import label as L
from services.runtime.errors import QnavError
from services.vision import detector as D
from services.vision.calibration import CalibrationError, Rectifier, load_calibration

MAX_IMAGE_PIXELS = 50_000_000


def read_gray(path: str) -> np.ndarray:
    """An image file as 2-D uint8 grey levels; QnavError when it cannot be read."""
    if not os.path.isfile(path):
        raise QnavError(f"{path}: no such image file")
    if os.path.getsize(path) > 512 * 1024 * 1024:
        raise QnavError(f"{path}: larger than 512 MiB")
    img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise QnavError(f"{path}: not an image OpenCV can read")
    if img.size > MAX_IMAGE_PIXELS:
        raise QnavError(f"{path}: {img.shape[1]}x{img.shape[0]} is more than {MAX_IMAGE_PIXELS} pixels")
    return img


class Detector:
    """Vision's detector with one camera model, for still images of any size."""

    def __init__(self, calibration: str | None = None, hfov_deg: float = L.CAMERA_HFOV_DEG,
                 scale: float = 1.0, scales: dict[int, float] | None = None, pan: float = 0.0, tilt: float = 0.0,
                 params: D.DetectorParams | None = None) -> None:
        try:
            self.cal = load_calibration(calibration) if calibration else None
        except CalibrationError as e:
            raise QnavError(str(e)) from None
        if not 1.0 <= hfov_deg <= 179.0:
            raise QnavError(f"--hfov {hfov_deg:g}: a field of view between 1 and 179 degrees")
        if not (math.isfinite(scale) and scale > 0):
            raise QnavError(f"--scale {scale:g}: a label scale above 0")
        self.hfov_deg, self.scale, self.scales = hfov_deg, scale, dict(scales or {})
        self.pan, self.tilt = pan, tilt
        self.params = params or D.DetectorParams(robust=True)
        # what Vision reports of a real camera's frame, without its range limit (a photo shows what it shows)
        self.rp = D.RangeParams(max_range=1e6, max_range_large=1e6, quality_spread=True)
        self._rect: dict[tuple[int, int], Rectifier] = {}

    def scale_of(self, code: int) -> float:
        return self.scales.get(code, self.scale)

    def prepare(self, img: np.ndarray) -> tuple[np.ndarray, L.CameraIntrinsics]:
        """The image undistorted, and its pinhole model."""
        h, w = img.shape
        if self.cal is None:
            return img, L.CameraIntrinsics(w, h, self.hfov_deg)
        r = self._rect.get((w, h))
        if r is None:
            try:
                r = self._rect[(w, h)] = Rectifier(self.cal, w, h)
            except CalibrationError as e:
                raise QnavError(f"calibration: {e}") from None
        return r.rectify(img), r.intrinsics()

    def run(self, img: np.ndarray) -> list[dict]:
        """One record per label found, nearest first."""
        img, K = self.prepare(img)
        out = []
        for s in D.sightings(D.detect(img, self.params), K, self.pan, self.tilt, self.scale_of, self.rp):
            det = s.detection
            sc = self.scale_of(s.code)
            d_label = D.label_distance(K, det, self.tilt, sc)
            out.append({
                "code": s.code,
                "label_distance_m": round(d_label, 4),
                "distance_m": round(s.range_m, 4),
                "heading_deg": round(math.degrees(s.heading_rad), 3),
                "distance_support_m": [round(s.distance.support[0], 4), round(s.distance.support[1], 4)],
                "heading_support_deg": [round(math.degrees(s.heading.support[0]), 3),
                                        round(math.degrees(s.heading.support[1]), 3)],
                "u": round(det.u, 2), "v": round(det.v, 2),
                "bar_height_px": round(det.bar_height_px, 2), "module_px": round(det.bar_width_px, 2),
                "view_deg": round(math.degrees(math.acos(max(-1.0, min(1.0, det.cos_view)))), 1),
                "contrast": round(det.contrast, 1),
                "scale": sc,
            })
        return sorted(out, key=lambda r: r["distance_m"])


def _line(path: str, recs: list[dict], K: L.CameraIntrinsics) -> str:
    head = f"{path}: {len(recs)} label{'s' if len(recs) != 1 else ''} ({K.width}x{K.height}, fx {K.fx:.1f} px)"
    rows = [f"  code {r['code']:2d}  label {r['label_distance_m']:.3f} m  box centre {r['distance_m']:.3f} m "
            f"[{r['distance_support_m'][0]:.2f}, {r['distance_support_m'][1]:.2f}]  heading {r['heading_deg']:+.2f} deg  "
            f"at ({r['u']:.0f}, {r['v']:.0f})  bars {r['bar_height_px']:.1f} px  view {r['view_deg']:.0f} deg"
            for r in recs]
    return "\n".join([head] + rows)


def cmd_detect(a) -> int:
    scales: dict[int, float] = {}
    for item in a.label_scale or ():
        code, _, s = item.partition("=")
        try:
            c, v = int(code), float(s)
        except ValueError:
            raise QnavError(f"--label-scale {item!r}: expected CODE=SCALE, e.g. 7=2") from None
        if not L.valid_code(c) or not (math.isfinite(v) and v > 0):
            raise QnavError(f"--label-scale {item!r}: a code {L.MIN_CODE}-{L.MAX_CODE} and a scale above 0")
        scales[c] = v
    det = Detector(a.calibration, a.hfov, a.scale, scales, math.radians(a.pan), math.radians(a.tilt))
    bad = 0
    for path in a.images:
        try:
            img = read_gray(path)
            recs = det.run(img)
            K = det.prepare(img)[1]
        except QnavError as e:
            print(e, file=sys.stderr, flush=True)
            bad += 1
            continue
        if a.json:
            print(json.dumps({"image": path, "width": K.width, "height": K.height, "fx": round(K.fx, 3),
                              "fy": round(K.fy, 3), "calibrated": det.cal is not None, "labels": recs}), flush=True)
        else:
            print(_line(path, recs, K), flush=True)
    return 2 if bad else 0
