"""``qnav calibrate``: a camera's calibration from chessboard images.

As OpenCV's calibration sample and ROS ``camera_calibration`` do it: in each
image ``cv2.findChessboardCorners`` looks for the board's inner corners
(``--board COLSxROWS``, e.g. 9x6), ``cv2.cornerSubPix`` refines them, and
``cv2.calibrateCamera`` (``cv2.fisheye.calibrate`` with ``--fisheye``)
fits the camera matrix and distortion to every view where the board was
found, with the squares' size ``--square`` in metres.  The file written
(OpenCV YAML, or ROS ``camera_info`` YAML with ``--format ros``) is what
``qnav camera --calibration`` and ``qnav detect --calibration`` read.
"""
from __future__ import annotations

import math
import os

import cv2
import numpy as np

from services.runtime.errors import QnavError
from services.vision.calibration import Calibration, save_calibration

MIN_VIEWS = 5
IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm")


def parse_board(text: str) -> tuple[int, int]:
    cols, sep, rows = text.lower().partition("x")
    try:
        c, r = int(cols), int(rows)
    except ValueError:
        raise QnavError(f"--board {text!r}: inner corners as COLSxROWS, e.g. 9x6") from None
    if not sep or c < 3 or r < 3 or c > 60 or r > 60:
        raise QnavError(f"--board {text!r}: inner corners as COLSxROWS, 3 to 60 each, e.g. 9x6")
    return c, r


def image_paths(items: list[str]) -> list[str]:
    """The images named, a folder standing for its images in name order."""
    out = []
    for it in items:
        if os.path.isdir(it):
            out += sorted(os.path.join(it, f) for f in os.listdir(it) if f.lower().endswith(IMAGE_EXTS))
        elif os.path.isfile(it):
            out.append(it)
        else:
            raise QnavError(f"{it}: no such image file or folder")
    if not out:
        raise QnavError("no chessboard images given")
    return out


def find_corners(gray: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """The board's inner corners (N, 1, 2), sub-pixel, or None."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
    ok, corners = cv2.findChessboardCorners(gray, board, flags=flags)
    if not ok:
        ok, corners = cv2.findChessboardCorners(gray, board, flags=cv2.CALIB_CB_ADAPTIVE_THRESH
                                                | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
    return cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)


def calibrate(paths: list[str], board: tuple[int, int], square_m: float, *, fisheye: bool = False,
              name: str = "camera", say=None) -> tuple[Calibration, dict]:
    """Calibrate from the images; (calibration, report)."""
    if not (math.isfinite(square_m) and 0.001 <= square_m <= 1.0):
        raise QnavError(f"--square {square_m:g}: the squares' side in metres, 0.001 to 1")
    cols, rows = board
    obj = np.zeros((cols * rows, 1, 3), np.float64)
    obj[:, 0, :2] = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2) * square_m
    objs, imgs, used, size = [], [], [], None
    skipped = []
    for p in paths:
        g = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
        if g is None:
            skipped.append((p, "not an image"))
            continue
        if size is None:
            size = (g.shape[1], g.shape[0])
        elif (g.shape[1], g.shape[0]) != size:
            skipped.append((p, f"{g.shape[1]}x{g.shape[0]}, not {size[0]}x{size[1]} like the first image"))
            continue
        c = find_corners(g, board)
        if c is None:
            skipped.append((p, f"no {cols}x{rows} chessboard found"))
            continue
        objs.append(obj.astype(np.float32))
        imgs.append(c.astype(np.float32))
        used.append(p)
        if say:
            say(f"{p}: board found")
    for p, why in skipped:
        if say:
            say(f"{p}: skipped ({why})")
    if len(used) < MIN_VIEWS:
        raise QnavError(f"the board was found in {len(used)} of {len(paths)} images; calibration needs at least "
                        f"{MIN_VIEWS} (better 15 or more, the board tilted and in every part of the image)")
    w, h = size
    if fisheye:
        K = np.eye(3)
        D = np.zeros((4, 1))
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        rms, K, D, rvecs, tvecs = cv2.fisheye.calibrate([o.reshape(-1, 1, 3).astype(np.float64) for o in objs],
                                                        [i.reshape(-1, 1, 2).astype(np.float64) for i in imgs],
                                                        size, K, D, flags=flags)
        model = "equidistant"
    else:
        rms, K, D, rvecs, tvecs = cv2.calibrateCamera(objs, imgs, size, None, None)
        model = "plumb_bob"
    per = []
    for o, i, rv, tv in zip(objs, imgs, rvecs, tvecs):
        if fisheye:
            proj, _ = cv2.fisheye.projectPoints(o.reshape(-1, 1, 3).astype(np.float64), rv, tv, K, D)
        else:
            proj, _ = cv2.projectPoints(o, rv, tv, K, D)
        per.append(float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - i.reshape(-1, 2)) ** 2, axis=1)))))
    cal = Calibration(w, h, K, np.asarray(D).ravel(), model, name, None, float(rms))
    report = {"images": len(paths), "used": len(used), "skipped": [f"{p}: {why}" for p, why in skipped],
              "rms_px": round(float(rms), 4), "fx": round(float(K[0, 0]), 3), "fy": round(float(K[1, 1]), 3),
              "cx": round(float(K[0, 2]), 3), "cy": round(float(K[1, 2]), 3),
              "distortion": [round(float(v), 6) for v in np.asarray(D).ravel()], "model": model,
              "hfov_deg": round(cal.hfov_deg, 3), "width": w, "height": h,
              "per_image_rms_px": {p: round(e, 4) for p, e in zip(used, per)}}
    return cal, report


def cmd_calibrate(a) -> int:
    import json
    import sys

    board = parse_board(a.board)
    if not (math.isfinite(a.square) and 0.001 <= a.square <= 1.0):
        raise QnavError(f"--square {a.square:g}: the squares' side in metres, 0.001 to 1")
    paths = image_paths(a.images)
    out_dir = os.path.dirname(os.path.abspath(a.out))
    if not os.path.isdir(out_dir):
        raise QnavError(f"--out {a.out}: no such directory {out_dir}")
    say = None if a.json else (lambda line: print(line, file=sys.stderr, flush=True))
    cal, rep = calibrate(paths, board, a.square, fisheye=a.fisheye, name=a.name, say=say)
    fmt = save_calibration(cal, a.out, a.format)
    rep["file"], rep["format"] = a.out, fmt
    if a.json:
        print(json.dumps(rep))
    else:
        print(f"wrote {a.out} ({fmt}): {rep['used']} of {rep['images']} views, RMS reprojection error "
              f"{rep['rms_px']:.3f} px")
        print(f"  fx {rep['fx']:.2f}  fy {rep['fy']:.2f}  cx {rep['cx']:.2f}  cy {rep['cy']:.2f} px  "
              f"({rep['width']}x{rep['height']}, horizontal field of view {rep['hfov_deg']:.2f} deg)")
        print(f"  {rep['model']} distortion {rep['distortion']}")
        worst = sorted(rep["per_image_rms_px"].items(), key=lambda kv: -kv[1])[:3]
        print("  worst views: " + ", ".join(f"{os.path.basename(p)} {e:.3f} px" for p, e in worst))
    return 0
