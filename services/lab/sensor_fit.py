"""Fit the fast sensor mode's model (``sim/sensor_model.py``) to the rendered camera and the real detector.

``qnav sensor-model fit SCENARIO... --out sim/sensor_model.json`` runs
rendered trials in process.  At every frame the simulated camera renders,
it also measures every label it draws from the truth
(:func:`sim.sensor_model.label_views`) and runs Vision's detector on the
frame (as Vision does, the simulator's parameters), and pairs each label
side in view with the detection of its code nearest to it.  The model's
tables are then the counts of those found per cell and the detector's pixel
errors per bar height.  ``qnav sensor-model check`` compares a model's
predicted detection rates with another set of rendered frames.

Trials run their own navigation, so the frames are the ones the robot
really takes (labels at the frame's edges, behind boxes, close and far),
not a bench's random views.
"""
from __future__ import annotations

import json
import math
import multiprocessing as mp
import os
import time
from collections.abc import Sequence

import numpy as np

from services.runtime.errors import QnavError

# a detection is paired with a view of its code when its centre is within this many pixels
MATCH_PX = 12.0


def _collect(args) -> dict:
    """One rendered trial's paired (view, detection) samples."""
    path, start, seed, max_time = args
    from services.launch.trial import run_trial
    from services.vision import detector as D
    from sim import sensor_model as SM

    cells: list[tuple[int, int, int, int]] = []
    found: list[bool] = []
    resid: list[tuple[int, float, float, float, float, float]] = []
    pairs: list[tuple[tuple[int, int, int, int], bool, bool]] = []   # a side in two frames running, in one cell
    frames = [0]
    prev: dict = {}

    def on_build(referee) -> None:
        cam = referee.driver.camera
        render = cam.render
        dp = D.DetectorParams()

        def wrapped(cam_x, cam_y, cam_z, yaw, tilt, landmarks=(), occluders=(), rng=None, light=1.0, **kw):
            img = render(cam_x, cam_y, cam_z, yaw, tilt, landmarks, occluders, rng=rng, light=light, **kw)
            frames[0] += 1
            views = SM.label_views(cam, cam_x, cam_y, cam_z, yaw, tilt, landmarks, occluders, light)
            now: dict = {}
            if not views:
                prev.clear()
                return img
            dets = D.detect(img, dp)
            used: set[int] = set()
            for vw in views:
                best, bd = None, MATCH_PX
                for j, d in enumerate(dets):
                    if d.code != vw.code or j in used:
                        continue
                    e = math.hypot(d.u - vw.u, d.v - vw.v)
                    if e < bd:
                        best, bd = j, e
                c = SM.cell(vw)
                cells.append(c)
                found.append(best is not None)
                key = (vw.landmark, vw.facing)
                now[key] = (c, best is not None)
                if key in prev and prev[key][0] == c:
                    pairs.append((c, prev[key][1], best is not None))
                if best is not None:
                    used.add(best)
                    d = dets[best]
                    resid.append((SM.bin_of(SM.HEIGHT_EDGES, vw.bar_height_px), d.u - vw.u, d.top_v - vw.top_v,
                                  d.bottom_v - vw.bottom_v, d.cos_view - vw.cos_view, d.skew - vw.skew))
            prev.clear()
            prev.update(now)
            return img

        cam.render = wrapped

    rec = run_trial(path, start=start, seed=seed, max_time=max_time, on_build=on_build)
    return {"cells": cells, "found": found, "resid": resid, "pairs": pairs, "frames": frames[0],
            "reached": rec["reached"],
            "scenario": rec["scenario"]}


def _jobs(scenarios: Sequence[str], trials: int, seed: int) -> list[tuple[str, int, int]]:
    from services.lab.experiment import trial_seed
    from sim.scenario import load_scenario

    out = []
    for path in scenarios:
        sc = load_scenario(path)
        for start in range(len(sc.starts)):
            for k in range(trials):
                out.append((path, start, trial_seed(seed, sc.name, start, k)))
    return out


def collect(scenarios: Sequence[str], trials: int = 1, seed: int = 0, max_time: float = 120.0,
            workers: int | None = None, quiet: bool = True) -> dict:
    """Paired samples from rendered trials of ``scenarios`` (every start, ``trials`` each)."""
    jobs = [(p, s, sd, max_time) for p, s, sd in _jobs(scenarios, trials, seed)]
    if not jobs:
        raise QnavError("qnav sensor-model: no scenarios")
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs)))
    out = {"cells": [], "found": [], "resid": [], "pairs": [], "frames": 0, "trials": 0}
    t0 = time.monotonic()
    with mp.get_context("spawn").Pool(workers) as pool:
        for r in pool.imap_unordered(_collect, jobs):
            out["cells"] += r["cells"]
            out["found"] += r["found"]
            out["resid"] += r["resid"]
            out["pairs"] += r["pairs"]
            out["frames"] += r["frames"]
            out["trials"] += 1
            if not quiet:
                print(f"  {out['trials']}/{len(jobs)} trials, {out['frames']} frames, {len(out['found'])} labels "
                      f"in view ({time.monotonic() - t0:.0f} s)", flush=True)
    return out


def fit(samples: dict) -> dict:
    """The model's tables from paired samples (see ``sim/sensor_model.py``)."""
    from sim import sensor_model as SM

    shape = (2, len(SM.VIS_EDGES) - 1, len(SM.HEIGHT_EDGES) - 1, len(SM.COS_EDGES) - 1)
    seen = np.zeros(shape, int)
    found = np.zeros(shape, int)
    for c, f in zip(samples["cells"], samples["found"]):
        seen[c] += 1
        found[c] += int(f)
    R = np.asarray(samples["resid"], float).reshape(-1, 6)
    nh = len(SM.HEIGHT_EDGES) - 1
    noise: dict = {}
    for k, col in (("u", 1), ("top", 2), ("bottom", 3)):
        allv = R[:, col] if len(R) else np.zeros(1)
        rows = []
        for h in range(nh):
            v = R[R[:, 0] == h, col] if len(R) else np.zeros(0)
            v = v if len(v) >= 20 else allv
            # robust: the median and the spread of the middle (outliers are the detector's rare misreadings)
            med = float(np.median(v))
            sd = float(1.4826 * np.median(np.abs(v - med)))
            rows.append([round(med, 4), round(max(0.05, sd), 4)])
        noise[k] = rows
    for k, col in (("cos", 4), ("skew", 5)):
        v = R[:, col] if len(R) else np.zeros(1)
        med = float(np.median(v))
        noise[k + "_bias"] = round(med, 4)
        noise[k + "_sd"] = round(float(1.4826 * np.median(np.abs(v - med))), 4)
    return {"version": 1, "edges": {"height_px": list(SM.HEIGHT_EDGES), "cos_view": list(SM.COS_EDGES),
                                    "visible": list(SM.VIS_EDGES)},
            "seen": seen.ravel().tolist(), "found": found.ravel().tolist(), "noise": noise,
            "stick": round(stickiness(samples.get("pairs", ()), seen, found), 4)}


def stickiness(pairs, seen: np.ndarray, found: np.ndarray) -> float:
    """How much a label side's outcome persists between frames running, in
    its cell: s in P(same outcome) = s + (1 - s) (p^2 + (1 - p)^2), p the
    cell's rate, over the cells whose rate lies strictly between 0 and 1
    (elsewhere every draw agrees anyway).  0: independent frames."""
    num = den = 0.0
    for c, a, b in pairs:
        n = seen[c]
        if n <= 0:
            continue
        p = found[c] / n
        if not 0.0 < p < 1.0:
            continue
        a0 = p * p + (1.0 - p) * (1.0 - p)
        num += float(a == b) - a0
        den += 1.0 - a0
    return float(min(1.0, max(0.0, num / den))) if den > 0 else 0.0


def check(model, samples: dict) -> dict:
    """How well ``model`` predicts held-out samples: found against predicted, overall and by height bin."""
    from sim import sensor_model as SM

    cells = samples["cells"]
    f = np.asarray(samples["found"], bool)
    p = np.asarray([model.p[c] for c in cells], float) if cells else np.zeros(0)
    hb = np.asarray([c[2] for c in cells], int) if cells else np.zeros(0, int)
    out = {"labels": int(len(f)), "found": int(f.sum()), "predicted": round(float(p.sum()), 1), "by_height": []}
    # persistence: of a side seen in two frames running in one cell whose rate is neither 0 nor 1, how often
    # the detector's outcome is the same in both, against what the model's ``stick`` gives
    same = expect = 0.0
    n = 0
    for c, a, b in samples.get("pairs", ()):
        q = float(model.p[c])
        if 0.0 < q < 1.0:
            a0 = q * q + (1.0 - q) * (1.0 - q)
            same += float(a == b)
            expect += model.stick + (1.0 - model.stick) * a0
            n += 1
    out["pairs"] = n
    out["same_outcome"] = round(same / n, 4) if n else None
    out["same_outcome_predicted"] = round(expect / n, 4) if n else None
    for h in range(len(SM.HEIGHT_EDGES) - 1):
        m = hb == h
        if m.any():
            out["by_height"].append({"height_px": [SM.HEIGHT_EDGES[h], SM.HEIGHT_EDGES[h + 1]], "labels": int(m.sum()),
                                     "found": int(f[m].sum()), "predicted": round(float(p[m].sum()), 1)})
    return out


def run_fit(scenarios: Sequence[str], out: str, trials: int = 1, seed: int = 0, max_time: float = 120.0,
            workers: int | None = None, quiet: bool = False, command: str = "") -> dict:
    samples = collect(scenarios, trials=trials, seed=seed, max_time=max_time, workers=workers, quiet=quiet)
    model = fit(samples)
    model["fitted"] = {"command": command, "scenarios": len(scenarios), "trials": samples["trials"],
                       "frames": samples["frames"], "labels_in_view": len(samples["found"]),
                       "found": int(sum(samples["found"])), "frame_pairs": len(samples["pairs"]), "seed": seed,
                       "max_time_s": max_time}
    d = os.path.dirname(os.path.abspath(out))
    os.makedirs(d, exist_ok=True)
    tmp = out + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(model, fh, indent=1)
        fh.write("\n")
    os.replace(tmp, out)
    return model["fitted"]


def run_check(scenarios: Sequence[str], model_path: str | None = None, trials: int = 1, seed: int = 1,
              max_time: float = 120.0, workers: int | None = None, quiet: bool = False) -> dict:
    from sim.sensor_model import SensorModel

    model = SensorModel.load(model_path)
    return check(model, collect(scenarios, trials=trials, seed=seed, max_time=max_time, workers=workers,
                                quiet=quiet))
