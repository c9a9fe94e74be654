"""Benchmark of the Vision system on frames rendered by ``sim/camera.py``.

Random views: one landmark placed in the field of view at a random distance
(scale 1: 0.6 to 4 m, scale 2: 1 to 10 m) and viewing angle (0 to 45 degrees
off its nearest side's normal, the worst a square box shows), random pan,
tilt (aimed at the label or level), arena lighting and light level, plus
distractor landmarks (some with the never-printed codes 0 and 31) and grey
occluders that may hide it.  The camera sees only the image; the truth (from
the scene) scores it.

Figures (``run_bench``):

* ``frame_ms_median``: detection plus sightings per 640 x 480 frame, all
  thresholds, OpenCV on one thread; ``render_ms_median`` likewise for the
  renderer.
* ``detection_rate_in_range``: fraction of the landmarks whose most head-on
  label is fully in view and unoccluded, from 0.6 m to 97 % of the range
  limit (3 m, 8 m for scale 2), that are reported with their code at their
  place; ``missed_in_range`` and ``miss_examples`` list the others.
* ``false_ids``: reports of a code that is not in the view, or at a place
  more than 10 degrees / 40 % of the distance away from that landmark.
* ``distance_error_median_m``, ``heading_error_median_deg``: of the correct
  reports, against the box's centre; ``truth_in_fuzzy_support``: how often the
  true distance and heading both lie in the reported fuzzy numbers' supports.
* ``by_distance``, ``by_view_angle``: detection rates (without the range
  limit, to show how far it reads) per bin.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import cv2
import numpy as np

from schemas import label as L
from services.core.fuzzy import wrap_angle
from services.vision.detector import DetectorParams, RangeParams, detect, sightings
from sim.camera import Camera, Landmark, Wall, box_walls


#: "In range" for the detection rate: within this fraction of the range limit
#: (right at the limit the estimate falls on either side of it, and a label
#: estimated beyond the limit is rightly not reported).
LIMIT_BAND = 0.97


@dataclass
class View:
    cam: tuple[float, float, float, float, float]    # x, y, z, world yaw of the optical axis, tilt
    pan: float
    landmarks: list[Landmark]
    occluders: list[Wall]
    light: float
    view_angle: list[float]                           # per landmark: angle off its nearest side's normal


def _view_angle(lm: Landmark, cx: float, cy: float) -> float:
    a = math.atan2(cy - lm.y, cx - lm.x) - lm.yaw
    a = (a + math.pi / 4) % (math.pi / 2) - math.pi / 4
    return abs(a)


def random_view(rng: np.random.Generator, *, large: bool | None = None, distractors: bool = True,
                occluders: bool = True, dist: float | None = None) -> View:
    """A random view with one landmark (index 0) in the field of view."""
    if large is None:
        large = rng.random() < 0.3
    s = 2.0 if large else 1.0
    d = dist if dist is not None else (rng.uniform(1.0, 10.0) if large else rng.uniform(0.6, 4.0))
    cx, cy = rng.uniform(0.0, 8.0), rng.uniform(0.0, 7.0)
    yaw = rng.uniform(-math.pi, math.pi)
    b = rng.uniform(-1, 1) * math.radians(L.CAMERA_HFOV_DEG / 2 - 5.0)
    lx, ly = cx + d * math.cos(yaw + b), cy + d * math.sin(yaw + b)
    theta = rng.uniform(-1, 1) * math.radians(45.0)
    lyaw = math.atan2(cy - ly, cx - lx) + theta
    used = set()
    code = int(rng.integers(L.MIN_CODE, L.MAX_CODE + 1))
    used.add(code)
    lz = L.DEFAULT_LABEL_Z * s
    lms = [Landmark(code, lx, ly, s, lz, lyaw)]
    walls: list[Wall] = []
    if distractors:
        for _ in range(int(rng.integers(0, 5))):
            if rng.random() < 0.15:
                c = int(rng.choice([0, 31]))          # never printed: must never be reported
            else:
                c = int(rng.integers(L.MIN_CODE, L.MAX_CODE + 1))
                if c in used:
                    continue
            used.add(c)
            r, a = rng.uniform(0.8, 7.0), yaw + rng.uniform(-0.6, 0.6)
            ox, oy = cx + r * math.cos(a), cy + r * math.sin(a)
            if min(math.hypot(ox - o.x, oy - o.y) for o in lms) < 0.6:
                continue
            lms.append(Landmark(c, ox, oy, 1.0, None, rng.uniform(-math.pi, math.pi)))
    if occluders:
        for _ in range(int(rng.integers(0, 4))):
            r, a = rng.uniform(0.5, min(6.0, d + 1.0)), yaw + rng.uniform(-0.5, 0.5)
            ox, oy = cx + r * math.cos(a), cy + r * math.sin(a)
            if min(math.hypot(ox - o.x, oy - o.y) for o in lms) < 0.5:
                continue
            h = float(rng.choice([0.2, 0.35, 0.5, 1.0]))
            if rng.random() < 0.5:
                walls += box_walls(ox, oy, rng.uniform(0.2, 0.6), rng.uniform(0.2, 0.6), h)
            else:
                wa = rng.uniform(-math.pi, math.pi)
                wl = rng.uniform(0.3, 1.5)
                walls.append(Wall(ox - wl * math.cos(wa), oy - wl * math.sin(wa), ox + wl * math.cos(wa),
                                  oy + wl * math.sin(wa), h))
    aim = math.atan2(lz - L.CAMERA_HEIGHT, d)
    tilt = aim + rng.uniform(-1, 1) * math.radians(5) if rng.random() < 0.6 else rng.uniform(-1, 1) * math.radians(6)
    pan = rng.uniform(-1, 1) * math.radians(L.PAN_LIMIT_DEG)
    return View((cx, cy, L.CAMERA_HEIGHT, yaw, tilt), pan, lms, walls, float(rng.uniform(0.35, 1.4)),
                [_view_angle(o, cx, cy) for o in lms])


def _truth(view: View, i: int) -> tuple[float, float]:
    """Distance and heading (robot body frame) of landmark i's box centre."""
    cx, cy, _, yaw, _ = view.cam
    lm = view.landmarks[i]
    robot_yaw = yaw - view.pan
    return math.hypot(lm.x - cx, lm.y - cy), wrap_angle(math.atan2(lm.y - cy, lm.x - cx) - robot_yaw)


def run_bench(quick: bool = False, seed: int = 1, n: int | None = None,
              params: DetectorParams | None = None, rp: RangeParams | None = None,
              camera: Camera | None = None) -> dict:
    """Render random views, run Vision on them, score it; see the module docstring.

    ``quick``: 150 frames instead of 1500.  ``camera``: another camera (e.g. a
    worse one: ``Camera(noise_sigma=7, blur_sigma=(0.9, 1.5))``)."""
    n = n if n is not None else (150 if quick else 1500)
    rp = rp or RangeParams()
    rng = np.random.default_rng(seed)
    cam = camera or Camera()
    K = cam.intrinsics
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    render_ms, frame_ms = [], []
    false_ids: list[dict] = []
    misses: list[dict] = []
    in_support = 0
    d_err, h_err = [], []
    in_range_total = in_range_hit = 0
    dist_bins = {1.0: np.arange(0.5, 4.01, 0.5), 2.0: np.arange(1.0, 10.01, 1.0)}
    by_dist = {s: [[0, 0] for _ in range(len(b) - 1)] for s, b in dist_bins.items()}
    ang_bins = np.array([0.0, 15.0, 30.0, 46.0])
    by_ang = [[0, 0] for _ in range(len(ang_bins) - 1)]
    try:
        for k in range(n):
            view = random_view(rng)
            vis: dict[int, float] = {}
            frng = np.random.default_rng(seed * 100003 + k)
            t0 = time.perf_counter()
            img = cam.render(*view.cam, view.landmarks, view.occluders, frng, light=view.light)
            t1 = time.perf_counter()
            scales = {lm.code: lm.scale for lm in view.landmarks}
            dets = detect(img, params)
            sts = sightings(dets, K, view.pan, view.cam[4], lambda c, sc=scales: sc.get(c, 1.0), rp)
            t2 = time.perf_counter()
            render_ms.append(1e3 * (t1 - t0))
            frame_ms.append(1e3 * (t2 - t1))
            # visibility (a second render with an id buffer; not timed)
            cam.render(*view.cam, view.landmarks, view.occluders, np.random.default_rng(0), light=view.light,
                       visibility=vis)
            by_code = {lm.code: i for i, lm in enumerate(view.landmarks)}
            found = set()
            for s in sts:
                i = by_code.get(s.code)
                if i is None or not L.valid_code(s.code):
                    false_ids.append({"frame": k, "code": s.code, "why": "not in view"})
                    continue
                td, th = _truth(view, i)
                he = abs(wrap_angle(s.heading_rad - th))
                if he > math.radians(10) or abs(s.range_m - td) > 0.4 * td:
                    false_ids.append({"frame": k, "code": s.code, "why": "misplaced",
                                      "dist": (round(s.range_m, 2), round(td, 2)),
                                      "heading_deg": round(math.degrees(he), 1)})
                    continue
                found.add(i)
                in_support += s.distance.contains(td) and s.heading.contains(th, 0.0)
                d_err.append(abs(s.range_m - td))
                h_err.append(math.degrees(he))
            det_codes = {d.code for d in dets}
            for i, lm in enumerate(view.landmarks):
                if not L.valid_code(lm.code) or vis.get(i, 0.0) < 0.99:
                    continue
                td, _ = _truth(view, i)
                if 0.6 <= td <= LIMIT_BAND * rp.limit(lm.scale):
                    in_range_total += 1
                    in_range_hit += i in found
                    if i not in found:
                        d_est = [round(s.range_m, 2) for s in sts if s.code == lm.code]
                        misses.append({"frame": k, "code": lm.code, "dist": round(td, 2), "scale": lm.scale,
                                       "view_deg": round(math.degrees(view.view_angle[i])), "read": lm.code in det_codes,
                                       "est": d_est})
                bins = dist_bins[lm.scale] if lm.scale in dist_bins else None
                if bins is not None:
                    j = int(np.searchsorted(bins, td, side="right")) - 1
                    if 0 <= j < len(bins) - 1:
                        by_dist[lm.scale][j][0] += 1
                        by_dist[lm.scale][j][1] += lm.code in det_codes
                if td <= rp.limit(lm.scale):
                    j = int(np.searchsorted(ang_bins, math.degrees(view.view_angle[i]), side="right")) - 1
                    by_ang[j][0] += 1
                    by_ang[j][1] += lm.code in det_codes
    finally:
        cv2.setNumThreads(threads)

    def rate(c):
        return round(c[1] / c[0], 3) if c[0] else None

    return {
        "frames": n,
        "frame_ms_median": round(float(np.median(frame_ms)), 3),
        "frame_ms_p95": round(float(np.percentile(frame_ms, 95)), 3),
        "render_ms_median": round(float(np.median(render_ms)), 3),
        "render_ms_p95": round(float(np.percentile(render_ms, 95)), 3),
        "detection_rate_in_range": round(in_range_hit / in_range_total, 4) if in_range_total else None,
        "in_range_labels": in_range_total,
        "missed_in_range": len(misses),
        "miss_examples": misses[:8],
        "false_ids": len(false_ids),
        "false_id_examples": false_ids[:5],
        "truth_in_fuzzy_support": round(in_support / len(d_err), 4) if d_err else None,
        "distance_error_median_m": round(float(np.median(d_err)), 4) if d_err else None,
        "distance_error_p95_m": round(float(np.percentile(d_err, 95)), 4) if d_err else None,
        "heading_error_median_deg": round(float(np.median(h_err)), 3) if h_err else None,
        "heading_error_p95_deg": round(float(np.percentile(h_err, 95)), 3) if h_err else None,
        "by_distance": {f"scale{int(s)}": {f"{b[j]:.1f}-{b[j + 1]:.1f}m": rate(by_dist[s][j]) for j in range(len(b) - 1)}
                        for s, b in dist_bins.items()},
        "by_view_angle": {f"{ang_bins[j]:.0f}-{min(45.0, ang_bins[j + 1]):.0f}deg": rate(by_ang[j])
                          for j in range(len(ang_bins) - 1)},
        "opencv_threads": 1,
    }


def main() -> None:
    import json
    import sys
    cam = Camera(noise_sigma=7.0, blur_sigma=(0.9, 1.5)) if "--harsh" in sys.argv else None
    print(json.dumps(run_bench(quick="--quick" in sys.argv, camera=cam), indent=2))


if __name__ == "__main__":
    main()
