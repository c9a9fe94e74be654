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
from typing import Callable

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
    if "--navigation" in sys.argv:
        print(json.dumps(navigation_cost(), indent=2))
        return
    cam = Camera(noise_sigma=7.0, blur_sigma=(0.9, 1.5)) if "--harsh" in sys.argv else None
    print(json.dumps(run_bench(quick="--quick" in sys.argv, camera=cam), indent=2))


def navigation_cost(scenarios: tuple[str, ...] = ("class1_single", "class2_small_obstacles", "class3_landmarks",
                                                    "class4_walls"),
                    starts: tuple[int, ...] = (0,), seeds: tuple[int, ...] = (0,), max_time: float = 240.0) -> dict:
    """What a real camera's defects cost the navigation: the same in-process
    trials with the simulated camera and with :class:`sim.camera.DegradedCamera`
    (the combined defects of the realistic bench, Vision in its robust mode)."""
    import os

    from services.launch.trial import run_trial
    from sim.camera import DegradedCamera
    from sim.scenario import SCENARIO_DIR

    rows = []
    for name in scenarios:
        for start in starts:
            for seed in seeds:
                path = os.path.join(SCENARIO_DIR, f"{name}.yaml")
                clean = run_trial(path, start=start, seed=seed, max_time=max_time)

                def degrade(referee, seed=seed):
                    referee.driver.camera = DegradedCamera(world_seed=seed, seed=seed)

                worse = run_trial(path, start=start, seed=seed, max_time=max_time, on_build=degrade,
                                  params={"vision": {"robust": "on"}})
                rows.append({"scenario": name, "start": start, "seed": seed,
                             "clean": {k: clean[k] for k in ("reached", "sim_time_s", "path_length_m", "collisions")},
                             "degraded": {k: worse[k] for k in ("reached", "sim_time_s", "path_length_m",
                                                                 "collisions")}})
    return {"trials": rows,
            "reached_clean": sum(r["clean"]["reached"] for r in rows),
            "reached_degraded": sum(r["degraded"]["reached"] for r in rows), "of": len(rows)}


if __name__ == "__main__":
    main()


# ====================================================================== realistic
"""``qnav bench vision --realistic``: the same scenes through a real camera's defects.

Every condition renders random views as :func:`run_bench` does (one
landmark in view, distractors with never-printed codes, occluders) and
passes each frame through what a real camera and room do to it
(``sim/camera.py``'s defects) before Vision sees it:

* ``lens_calibrated``: barrel distortion (k1 -0.25, k2 0.07), undistorted
  with the true calibration; ``lens_focal_5pct``: the same lens, undistorted
  with a calibration whose focal length is 5 % too long;
* ``perspective_45_60``: a label sheet seen 45 to 60 degrees off its normal
  (a flat sheet pasted in perspective where the box's label would be);
* ``motion_blur_7px``, ``defocus_2px``, ``noise_12``, ``jpeg_30``,
  ``light_1.3_to_0.35`` (a gradient in a random direction), ``glare`` (a
  saturating highlight, half the time on the label), ``clutter`` (a textured
  backdrop instead of the room), ``occlusion`` (a post in front of the
  label; a label is "in range" here when at least 85 % of it shows);
* ``combined``: the calibrated lens, motion blur up to 7 px, defocus up to
  2 px, noise 2 to 12, JPEG 30 to 95, a light gradient, glare a third of the
  time and a clutter backdrop half the time, all at once;
* ``no_label``: frames with no label at all (occluders, distractor boxes
  without labels are not drawn: only walls, backdrops, stripes), with the
  combined defects: every report is a false identification.

Figures per condition: detection in range, false identifications, distance
error median and p95 (metres and percent of the distance), heading error
median, and how often the true distance (and heading) lies in the fuzzy
number's support.
"""

LENS_D = (-0.25, 0.07, 0.0004, -0.0003, -0.01)
LENS_PAD = 32   # px: the barrel lens above sees up to 25 px beyond the 640 x 480 pinhole frame
CONDITIONS = ("clean", "lens_calibrated", "lens_focal_5pct", "perspective_45_60", "motion_blur_7px", "defocus_2px",
              "noise_12", "jpeg_30", "light_1.3_to_0.35", "glare", "clutter", "occlusion", "combined", "no_label")


def _post(view: View, rng: np.random.Generator) -> Wall:
    """A thin post between the camera and the target landmark, across part of its label."""
    cx, cy = view.cam[0], view.cam[1]
    lm = view.landmarks[0]
    dx, dy = lm.x - cx, lm.y - cy
    d = math.hypot(dx, dy)
    f = rng.uniform(0.4, 0.75)
    px, py = cx + f * dx, cy + f * dy
    nx, ny = -dy / d, dx / d
    off = rng.uniform(-0.12, 0.12) * f * lm.scale
    w = rng.uniform(0.01, 0.03) * f * lm.scale
    px, py = px + off * nx, py + off * ny
    return Wall(px - w * nx, py - w * ny, px + w * nx, py + w * ny, 1.2)


def _oblique_view(rng: np.random.Generator) -> tuple[View, tuple]:
    """A view whose target is a flat sheet 45 to 60 degrees off its normal,
    pasted where a box's label would be; the landmark (index 0) is kept for
    the truth (its box centre) but not drawn."""
    view = random_view(rng, distractors=False, occluders=False)   # (pasted last, the sheet would cover nearer things)
    lm = view.landmarks[0]
    cx, cy = view.cam[0], view.cam[1]
    to_cam = math.atan2(cy - lm.y, cx - lm.x)
    facing = to_cam + math.copysign(math.radians(rng.uniform(45.0, 60.0)), rng.uniform(-1, 1))
    hs = 0.5 * L.BOX_SIDE_M * lm.scale
    lyaw = facing                                    # the box's side 0 faces ``facing``
    lm2 = Landmark(lm.code, lm.x, lm.y, lm.scale, lm.label_z, lyaw)
    sheet = (lm.x + (hs + 0.002) * math.cos(facing), lm.y + (hs + 0.002) * math.sin(facing),
             L.label_centre_z(lm.scale, lm.label_z), facing, L.SHEET_W_M * lm.scale, L.SHEET_H_M * lm.scale)
    view = View(view.cam, view.pan, [lm2] + view.landmarks[1:], view.occluders, view.light,
                [math.radians(50.0)] + view.view_angle[1:])
    return view, sheet


def run_realistic(quick: bool = False, seed: int = 3, n: int | None = None,
                  conditions: tuple[str, ...] = CONDITIONS, params: DetectorParams | None = None,
                  rp: RangeParams | None = None, hook: Callable | None = None) -> dict:
    """See the section's docstring; ``quick``: 40 frames a condition (80 without a label) instead of 300 (600).

    ``hook(cond, k, img, view, sightings, visibility)``, if given, sees every frame as Vision got it (for
    looking at misses and false identifications)."""
    from services.vision.calibration import Calibration, Rectifier
    from sim.camera import (clutter, defocus, glare, jpeg, lens_distort, motion_blur, padded_camera, photograph,
                            sensor_noise, uneven_light)

    n = n if n is not None else (40 if quick else 300)
    # Vision's real-camera mode (VisionParams.robust): second chances and a distance widened by image quality
    params = params or DetectorParams(robust=True)
    rp = rp or RangeParams(quality_spread=True)
    cam = Camera()
    K = cam.intrinsics
    # the lens sees beyond the pinhole frame (barrel distortion): those frames are rendered LENS_PAD px wider
    cam_wide = padded_camera(cam, LENS_PAD)
    Km = np.array([[K.fx, 0, K.cx], [0, K.fy, K.cy], [0, 0, 1.0]])
    rect_true = Rectifier(Calibration(K.width, K.height, Km, LENS_D))
    Kw = Km.copy()
    Kw[0, 0] *= 1.05
    Kw[1, 1] *= 1.05
    rect_wrong = Rectifier(Calibration(K.width, K.height, Kw, LENS_D))
    brng = np.random.default_rng(seed + 999)
    backdrops = [clutter(K.height, K.width, brng) for _ in range(24)]
    tex = {c: label_texture_hi(c) for c in range(L.MIN_CODE, L.MAX_CODE + 1)}
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    out: dict[str, dict] = {}
    total_frames = total_false = 0
    try:
        for cond in conditions:
            if cond not in CONDITIONS:
                raise ValueError(f"unknown condition {cond!r}; known: {', '.join(CONDITIONS)}")
            ci = CONDITIONS.index(cond)             # the same frames whichever conditions run
            rng = np.random.default_rng([seed, ci])
            frames = 2 * n if cond == "no_label" else n
            st = {"in_range": 0, "hit": 0, "false": 0, "d_err": [], "d_rel": [], "h_err": [], "in_support": 0,
                  "d_in_support": 0, "ms": [], "false_examples": [], "spread": []}
            for k in range(frames):
                sheet = None
                if cond == "perspective_45_60":
                    view, sheet = _oblique_view(rng)
                else:
                    view = random_view(rng, distractors=True, occluders=cond != "no_label")
                if cond == "occlusion":
                    view.occluders.append(_post(view, rng))
                if cond == "no_label":
                    # no label at all: walls and boxes stand there, the labelled landmarks do not
                    walls = list(view.occluders)
                    for lm in view.landmarks:
                        walls += box_walls(lm.x, lm.y, L.BOX_SIDE_M * lm.scale, L.BOX_SIDE_M * lm.scale,
                                           L.BOX_HEIGHT_M * lm.scale)
                    view = View(view.cam, view.pan, [], walls, view.light, [])
                combined = cond in ("combined", "no_label")
                backdrop = None
                if cond == "clutter" or (combined and rng.random() < 0.5):
                    backdrop = backdrops[int(rng.integers(len(backdrops)))]
                frng = np.random.default_rng([seed, ci, k])
                drawn = view.landmarks[1:] if sheet is not None else view.landmarks
                lens = cond in ("lens_calibrated", "lens_focal_5pct") or combined
                if lens:
                    wide = None if backdrop is None else cv2.copyMakeBorder(backdrop, *(LENS_PAD,) * 4, cv2.BORDER_REFLECT)
                    img = cam_wide.render(*view.cam, drawn, view.occluders, frng, light=view.light, backdrop=wide)
                else:
                    img = cam.render(*view.cam, drawn, view.occluders, frng, light=view.light, backdrop=backdrop)
                vis: dict[int, float] = {}
                if view.landmarks and sheet is None:
                    cam.render(*view.cam, view.landmarks, view.occluders, np.random.default_rng(0), light=view.light,
                               visibility=vis)
                if sheet is not None:
                    x, y, z, facing, sw, sh = sheet
                    grey = float(np.clip(R_PAPER_GREY * view.light, 40, 250))
                    img = photograph(tex[view.landmarks[0].code], sw, sh, (x, y, z), facing, view.cam, K, img,
                                     paper=grey, ink=grey * 0.08)
                    corners, depth = _sheet_uv(K, sheet, view.cam)
                    inside = bool((depth > 0.05).all() and (corners[:, 0] >= 2).all() and (corners[:, 0] <= K.width - 3).all()
                                  and (corners[:, 1] >= 2).all() and (corners[:, 1] <= K.height - 3).all())
                    vis[0] = 1.0 if inside else 0.0
                Kd = K
                if lens:
                    img = lens_distort(img, K, LENS_D, LENS_PAD)
                if cond == "motion_blur_7px":
                    img = motion_blur(img, 7.0)
                elif cond == "defocus_2px":
                    img = defocus(img, 2.0)
                elif cond == "noise_12":
                    img = sensor_noise(img, 12.0, frng)
                elif cond == "jpeg_30":
                    img = jpeg(img, 30)
                elif cond == "light_1.3_to_0.35":
                    img = uneven_light(img, 1.3, 0.35, float(frng.uniform(0, 360)))
                elif cond == "glare":
                    img = _glare(img, view, K, frng, on_label=frng.random() < 0.5)
                elif combined:
                    img = motion_blur(img, float(frng.uniform(0, 7)), float(frng.uniform(-20, 20)))
                    img = defocus(img, float(frng.uniform(0, 2)))
                    img = uneven_light(img, float(frng.uniform(1.0, 1.3)), float(frng.uniform(0.35, 0.8)),
                                       float(frng.uniform(0, 360)))
                    if frng.random() < 1 / 3:
                        img = _glare(img, view, K, frng, on_label=frng.random() < 0.5)
                    img = sensor_noise(img, float(frng.uniform(2, 12)), frng)
                    img = jpeg(img, int(frng.integers(30, 96)))
                t0 = time.perf_counter()
                if cond == "lens_focal_5pct":
                    img, Kd = rect_wrong.rectify(img), rect_wrong.intrinsics()
                elif cond == "lens_calibrated" or combined:
                    img, Kd = rect_true.rectify(img), rect_true.intrinsics()
                scales = {lm.code: lm.scale for lm in view.landmarks}
                dets = detect(img, params)
                sts = sightings(dets, Kd, view.pan, view.cam[4], lambda c, sc=scales: sc.get(c, 1.0), rp)
                st["ms"].append(1e3 * (time.perf_counter() - t0))
                if hook is not None:
                    hook(cond, k, img, view, sts, vis)
                _score(st, view, vis, sts, k, rp, 0.85 if cond == "occlusion" else 0.99)
            total_frames += frames
            total_false += st["false"]
            out[cond] = _figures(st, frames)
    finally:
        cv2.setNumThreads(threads)
    return {"frames": total_frames, "false_ids": total_false, "opencv_threads": 1, "conditions": out}


R_PAPER_GREY = 0.86 * 255.0 * 0.95


def label_texture_hi(code: int) -> np.ndarray:
    from sim.camera import label_texture
    return label_texture(code, 1)


def _sheet_uv(K, sheet, cam_pose):
    from sim.camera import project_points, sheet_corners
    x, y, z, facing, sw, sh = sheet
    return project_points(K, sheet_corners(x, y, z, facing, sw, sh), *cam_pose)


def _glare(img, view: View, K, rng, on_label: bool) -> np.ndarray:
    from sim.camera import glare, project_points
    if on_label and view.landmarks:
        lm = view.landmarks[0]
        uv, d = project_points(K, [[lm.x, lm.y, L.label_centre_z(lm.scale, lm.label_z)]], *view.cam)
        u, v = (uv[0] + rng.normal(0, 25, 2)) if d[0] > 0.05 and np.isfinite(uv).all() else (320.0, 240.0)
    else:
        u, v = rng.uniform(0, K.width), rng.uniform(0, K.height)
    return glare(img, float(u), float(v), float(rng.uniform(10, 45)), float(rng.uniform(60, 160)))


def _score(st: dict, view: View, vis: dict, sts, k: int, rp: RangeParams, vis_min: float) -> None:
    by_code = {lm.code: i for i, lm in enumerate(view.landmarks)}
    found = set()
    for s in sts:
        i = by_code.get(s.code)
        if i is None or not L.valid_code(s.code):
            st["false"] += 1
            if len(st["false_examples"]) < 5:
                st["false_examples"].append({"frame": k, "code": s.code, "why": "not in view"})
            continue
        td, th = _truth(view, i)
        he = abs(wrap_angle(s.heading_rad - th))
        if he > math.radians(10) or abs(s.range_m - td) > 0.4 * td:
            st["false"] += 1
            if len(st["false_examples"]) < 5:
                st["false_examples"].append({"frame": k, "code": s.code, "why": "misplaced",
                                             "dist": (round(s.range_m, 2), round(td, 2)),
                                             "heading_deg": round(math.degrees(he), 1)})
            continue
        found.add(i)
        st["d_in_support"] += s.distance.contains(td)
        st["in_support"] += s.distance.contains(td) and s.heading.contains(th, 0.0)
        st["d_err"].append(abs(s.range_m - td))
        st["d_rel"].append(abs(s.range_m - td) / td)
        lo, hi = s.distance.support
        st["spread"].append(0.5 * (hi - lo) / s.range_m)
        st["h_err"].append(math.degrees(he))
    for i, lm in enumerate(view.landmarks):
        if not L.valid_code(lm.code) or vis.get(i, 0.0) < vis_min:
            continue
        td, _ = _truth(view, i)
        if 0.6 <= td <= LIMIT_BAND * rp.limit(lm.scale):
            st["in_range"] += 1
            st["hit"] += i in found


def _figures(st: dict, frames: int) -> dict:
    def q(xs, p, nd=4):
        return round(float(np.percentile(xs, p)), nd) if xs else None

    m = len(st["d_err"])
    return {
        "frames": frames,
        "in_range_labels": st["in_range"],
        "in_range_found": st["hit"],
        "detection_rate_in_range": round(st["hit"] / st["in_range"], 4) if st["in_range"] else None,
        "false_ids": st["false"],
        "false_id_examples": st["false_examples"],
        "distance_error_median_m": q(st["d_err"], 50),
        "distance_error_p95_m": q(st["d_err"], 95),
        "distance_error_median_pct": q([100 * x for x in st["d_rel"]], 50, 2),
        "distance_error_p95_pct": q([100 * x for x in st["d_rel"]], 95, 2),
        "heading_error_median_deg": q(st["h_err"], 50, 3),
        "distance_spread_median_pct": q([100 * x for x in st["spread"]], 50, 2),
        "distance_in_fuzzy_support": round(st["d_in_support"] / m, 4) if m else None,
        "truth_in_fuzzy_support": round(st["in_support"] / m, 4) if m else None,
        "frame_ms_median": q(st["ms"], 50, 2),
    }


def run_realistic_seeds(seeds, quick: bool = False, n: int | None = None) -> dict:
    """:func:`run_realistic` on each of ``seeds`` and the figures summed: per
    condition the detection rate over all the seeds' labels in range, the
    false identifications over all their frames; the distance error's median
    and p95, the truth in the support and Vision's median time a frame as
    their range over the seeds (``*_range``: lowest, highest); the other
    figures only in ``per_seed``, each seed's own result."""
    seeds = tuple(seeds)
    if not seeds:
        raise ValueError("no seeds")
    runs = [run_realistic(quick=quick, seed=s, n=n) for s in seeds]
    conds: dict[str, dict] = {}
    for c in runs[0]["conditions"]:
        fs = [r["conditions"][c] for r in runs]
        labels = sum(f["in_range_labels"] for f in fs)
        hits = sum(f["in_range_found"] for f in fs)

        def rng(key, fs=fs):
            xs = [f[key] for f in fs if f[key] is not None]
            return [min(xs), max(xs)] if xs else None

        conds[c] = {"frames": sum(f["frames"] for f in fs), "in_range_labels": labels, "in_range_found": hits,
                    "detection_rate_in_range": round(hits / labels, 4) if labels else None,
                    "false_ids": sum(f["false_ids"] for f in fs),
                    "false_id_examples": [dict(e, seed=s) for s, f in zip(seeds, fs) for e in f["false_id_examples"]][:10],
                    "distance_error_median_pct_range": rng("distance_error_median_pct"),
                    "distance_error_p95_pct_range": rng("distance_error_p95_pct"),
                    "truth_in_fuzzy_support_range": rng("truth_in_fuzzy_support"),
                    "frame_ms_median_range": rng("frame_ms_median")}
    return {"seeds": list(seeds), "frames": sum(r["frames"] for r in runs),
            "false_ids": sum(r["false_ids"] for r in runs), "opencv_threads": runs[0]["opencv_threads"],
            "conditions": conds,
            "per_seed": {str(s): r for s, r in zip(seeds, runs)}}


def run_realistic_bench(quick: bool = False) -> dict:
    """``qnav bench vision --realistic`` (see :func:`run_realistic`)."""
    return run_realistic(quick=quick)


def realistic_table(res: dict) -> str:
    """The realistic bench's figures as a text table, one condition a row
    (several seeds': :func:`run_realistic_seeds`'s ranges)."""
    if "seeds" in res:
        def span(v, fmt):
            return "-" if v is None else f"{fmt.format(v[0])}-{fmt.format(v[1])}"

        lines = [f"{'condition':20s}{'detect':>9s}{'labels':>8s}{'false':>7s}{'d err % (seeds)':>18s}"
                 f"{'p95 % (seeds)':>16s}{'d,h in supp':>14s}{'ms':>12s}"]
        for cond, f in res["conditions"].items():
            det = "-" if f["detection_rate_in_range"] is None else f"{f['detection_rate_in_range']:.3f}"
            lines.append(f"{cond:20s}{det:>9s}{f['in_range_labels']:>8d}{f['false_ids']:>7d}"
                         f"{span(f['distance_error_median_pct_range'], '{:.2f}'):>18s}"
                         f"{span(f['distance_error_p95_pct_range'], '{:.2f}'):>16s}"
                         f"{span(f['truth_in_fuzzy_support_range'], '{:.3f}'):>14s}"
                         f"{span(f['frame_ms_median_range'], '{:.1f}'):>12s}")
        lines.append(f"seeds {','.join(map(str, res['seeds']))}: {res['frames']} frames, {res['false_ids']} false "
                     f"identifications (OpenCV on {res['opencv_threads']} thread)")
        return "\n".join(lines)
    cols = [("detection_rate_in_range", "detect", "{:.3f}"), ("in_range_labels", "labels", "{}"),
            ("false_ids", "false", "{}"), ("distance_error_median_pct", "d err %", "{:.2f}"),
            ("distance_error_p95_pct", "p95 %", "{:.2f}"), ("heading_error_median_deg", "h err deg", "{:.2f}"),
            ("distance_spread_median_pct", "spread %", "{:.1f}"), ("distance_in_fuzzy_support", "d in supp", "{:.3f}"),
            ("truth_in_fuzzy_support", "d,h in supp", "{:.3f}"), ("frame_ms_median", "ms", "{:.1f}")]
    lines = [f"{'condition':20s}" + "".join(f"{h:>12s}" for _, h, _ in cols)]
    for cond, f in res["conditions"].items():
        lines.append(f"{cond:20s}" + "".join(f"{'-' if f[k] is None else fmt.format(f[k]):>12s}" for k, _, fmt in cols))
    lines.append(f"{res['frames']} frames, {res['false_ids']} false identifications "
                 f"(OpenCV on {res['opencv_threads']} thread)")
    return "\n".join(lines)
