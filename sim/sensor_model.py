"""The fast sensor mode (issue 18): what Vision's detector would find, from the truth.

Instead of rendering a frame for Vision to search, the simulated camera
reads each label it would draw straight from the scene
(:meth:`sim.camera.Camera.labels_in_view`): where the sheet's centre, the
bars' top and bottom, the first and last bar fall in the image, how much of
the sheet is in the frame and unhidden, how obliquely it is seen.  A
*sensor model* fitted to the rendered camera and the real detector then
decides which of these the detector would find, and adds the detector's
pixel errors.  The result travels as :class:`schemas.messages.LabelDetections`
(``base/labels``), what a smart camera that finds the labels on board would
publish, and Vision turns it into fuzzy sightings and confirms them over
frames exactly as it does its own detections.

The model (``sim/sensor_model.json``, written by ``qnav sensor-model fit``,
``services/lab/sensor_fit.py``) holds:

* the probability that the detector finds a label, by whether the bars and
  the code column lie wholly inside the frame, the visible fraction of the
  sheet, the bars' height in pixels and the cosine of the viewing angle
  (counts per cell; a cell with few samples falls back to the coarser
  table without the viewing angle, then without the height);
* the detector's pixel errors against the projected truth, by bar height:
  the median and spread of the sheet centre's column and of the bars' top
  and bottom rows, and the median and spread of its viewing-angle cosine and
  skew;
* how much a label's outcome persists from one frame to the next
  (``stick``): the detector finds or misses a label seen from about the same
  place in about the same way, and Vision's confirmation over frames
  depends on it.  With probability ``stick`` a label in view in the
  previous frame, in the same table cell, keeps that frame's outcome;
  otherwise it is drawn from its cell's rate.

Everything random comes from the ``rng`` given to :meth:`SensorModel.detect`.
"""
from __future__ import annotations

import bisect
import json
import math
import os
from dataclasses import dataclass
from typing import Iterable

import numpy as np

from schemas import label as L
from sim.camera import Camera

DEFAULT_PATH = os.path.join(os.path.dirname(os.path.abspath(__file__)), "sensor_model.json")

#: bin edges of the model's tables (a value falls in bin i when edges[i] <= value < edges[i + 1])
HEIGHT_EDGES = (0.0, 6.0, 8.0, 10.0, 12.0, 16.0, 24.0, 40.0, 80.0, 1e9)    # bars' height, pixels
COS_EDGES = (0.0, 0.2, 0.45, 0.7, 0.87, 1.01)                             # cos of the viewing angle
VIS_EDGES = (0.0, 0.5, 0.75, 0.9, 0.97, 0.995, 1.01)                      # visible fraction of the sheet
MIN_CELL = 25     # samples a cell needs before its own rate is used


@dataclass(frozen=True)
class LabelView:
    """One label side as the camera would see it, from the truth (pixels: u right, v down)."""

    landmark: int
    code: int
    scale: float
    u: float               # the sheet's centre
    v: float
    top_v: float           # the bars' top and bottom rows at the sheet's centre column
    bottom_v: float
    bar_width_px: float    # one module, along the rows
    cos_view: float        # cos of the angle between the label's normal and the way to the camera
    skew: float            # (last bar's height - first bar's height) / height, as the detector measures it
    bars_u: tuple[float, float]
    contrast: float        # paper minus ink, grey levels
    visible: float         # fraction of the sheet in the frame and not hidden
    framed: bool           # the bars, the code column and the quiet zone beside it wholly inside the frame
    facing: int = 0        # which way the side faces, whole degrees (a box's sides are told apart by it)

    @property
    def bar_height_px(self) -> float:
        return self.bottom_v - self.top_v


def bin_of(edges: tuple[float, ...], x: float) -> int:
    return max(0, min(len(edges) - 2, bisect.bisect_right(edges, x) - 1))


def cell(view: LabelView) -> tuple[int, int, int, int]:
    """The model's table cell of a view: (framed, visible bin, height bin, cos bin)."""
    return (int(view.framed), bin_of(VIS_EDGES, view.visible), bin_of(HEIGHT_EDGES, view.bar_height_px),
            bin_of(COS_EDGES, view.cos_view))


# the sheet points a view is measured at (metres on the sheet, from its top
# left): centre; the bars' top and bottom on the centre line; the bars' left
# and right ends at mid height; the first and last bar's top and bottom at
# their middles (as the detector measures its skew); the sheet's right edge
# at the bars' top and bottom
_XC, _YC = 0.5 * L.SHEET_W_M, 0.5 * L.SHEET_H_M
_XB0, _XB1 = L.QUIET_LEFT_M, L.QUIET_LEFT_M + L.BARS_W_M
_XM0, _XM1 = _XB0 + 0.5 * L.MODULE_M, _XB1 - 0.5 * L.MODULE_M
_VIEW_XS = np.array([_XC, _XC, _XC, _XB0, _XB1, _XM0, _XM0, _XM1, _XM1, L.SHEET_W_M, L.SHEET_W_M])
_VIEW_YS = np.array([_YC, L.BARS_Y0_M, L.BARS_Y1_M, _YC, _YC, L.BARS_Y0_M, L.BARS_Y1_M, L.BARS_Y0_M, L.BARS_Y1_M,
                     L.BARS_Y0_M, L.BARS_Y1_M])
_DOWN = np.array([0.0, 0.0, -1.0])


def label_views(camera: Camera, cam_x: float, cam_y: float, cam_z: float, yaw: float, tilt: float,
                landmarks: Iterable = (), occluders: Iterable = (), light: float = 1.0) -> list[LabelView]:
    """Every label side facing the camera, measured from the truth."""
    out = []
    W, H = camera.width, camera.height
    for lm, code, s, q, _uv, vis, white in camera.labels_in_view(cam_x, cam_y, cam_z, yaw, tilt, landmarks,
                                                                    occluders, light):
        tl, tr = q[0], q[1]
        r = tr - tl
        r = r / max(1e-9, math.hypot(r[0], r[1]))
        xs, ys = _VIEW_XS * s, _VIEW_YS * s
        pts = tl + r * xs[:, None] + _DOWN * ys[:, None]
        uv, depth = camera.project(pts, cam_x, cam_y, cam_z, yaw, tilt)
        if not np.all(depth > 0.05) or not np.all(np.isfinite(uv)):
            continue
        u, (_, top), (_, bot) = uv[0][0], uv[1], uv[2]
        v = 0.5 * (top + bot)            # the detector's centre row: half way between the bars' ends
        if bot - top <= 0.5:
            continue
        h0 = uv[6, 1] - uv[5, 1]
        h1 = uv[8, 1] - uv[7, 1]
        n = np.array([r[1], -r[0]])                       # the label's normal, towards its viewers
        c = 0.5 * (tl + q[2])
        to_cam = np.array([cam_x - c[0], cam_y - c[1]])
        cos_view = float(max(0.0, n @ to_cam) / max(1e-9, math.hypot(*to_cam)))
        box = uv[3:]
        framed = bool(np.all(box[:, 0] >= 0.0) and np.all(box[:, 0] <= W - 1) and np.all(box[:, 1] >= 0.0)
                      and np.all(box[:, 1] <= H - 1))
        out.append(LabelView(lm, code, s, float(u), float(v), float(top), float(bot),
                             float(abs(uv[4, 0] - uv[3, 0]) / (2 * L.N_BARS - 1)), cos_view,
                             float((h1 - h0) / max(1e-9, bot - top)), (float(uv[3, 0]), float(uv[4, 0])),
                             float(white * (1.0 - 0.07 / 0.86)), float(vis), framed,
                             int(round(math.degrees(math.atan2(n[1], n[0])))) % 360))
    return out


class SensorModel:
    """The fitted detection probabilities and pixel errors; see the module docstring."""

    def __init__(self, data: dict) -> None:
        self.data = data
        if data.get("version") != 1:
            raise ValueError(f"version {data.get('version')!r}: this qnav reads version 1")
        edges = data.get("edges") or {}
        if (tuple(edges.get("height_px", ())) != HEIGHT_EDGES or tuple(edges.get("cos_view", ())) != COS_EDGES
                or tuple(edges.get("visible", ())) != VIS_EDGES):
            raise ValueError("its bins are not this qnav's: fit it again (qnav sensor-model fit)")
        shape = (2, len(VIS_EDGES) - 1, len(HEIGHT_EDGES) - 1, len(COS_EDGES) - 1)
        self.found = np.asarray(data["found"], float).reshape(shape)
        self.seen = np.asarray(data["seen"], float).reshape(shape)
        if not (np.all(np.isfinite(self.seen)) and np.all(np.isfinite(self.found))) or np.any(self.found < 0) \
                or np.any(self.found > self.seen):
            raise ValueError("its found counts must be finite and lie between 0 and its seen counts")
        self.p = self._rates()
        noise = data["noise"]
        nh = len(HEIGHT_EDGES) - 1
        self.noise = {k: np.asarray(noise[k], float) for k in ("u", "top", "bottom")}   # (height bins, 2): median, sd
        for k, a in self.noise.items():
            if a.shape != (nh, 2) or not np.all(np.isfinite(a)) or np.any(a[:, 1] < 0):
                raise ValueError(f"its noise[{k!r}] must be {nh} pairs (median, spread >= 0) of finite numbers")
        vals = [float(noise[k]) for k in ("cos_bias", "cos_sd", "skew_bias", "skew_sd")] + [float(data["stick"])]
        if not all(math.isfinite(v) for v in vals) or vals[1] < 0 or vals[3] < 0 or not 0.0 <= vals[4] <= 1.0:
            raise ValueError("its cos and skew errors must be finite with spreads >= 0, and stick in [0, 1]")
        self.cos_bias, self.cos_sd, self.skew_bias, self.skew_sd, self.stick = vals

    def _rates(self) -> np.ndarray:
        """Each cell's detection rate.  A cell with fewer than MIN_CELL
        samples takes the rate without the viewing angle, and where that has
        too few too, the rate of the nearest height with enough (never the
        average over all heights: near labels would lend their rate to far
        ones); with no height that has enough, 0."""
        f, n = self.found, self.seen
        f3, n3 = f.sum(axis=3), n.sum(axis=3)          # without the viewing angle: (framed, visible, height)
        p3 = np.zeros_like(f3)
        nh = f3.shape[2]
        for a in range(f3.shape[0]):
            for b in range(f3.shape[1]):
                ok = [h for h in range(nh) if n3[a, b, h] >= MIN_CELL]
                for h in range(nh):
                    if ok:
                        k = min(ok, key=lambda j: (abs(j - h), j))
                        p3[a, b, h] = f3[a, b, k] / n3[a, b, k]
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(n >= MIN_CELL, f / np.maximum(n, 1), p3[..., None])

    @classmethod
    def load(cls, path: str | None = None) -> "SensorModel":
        path = path or DEFAULT_PATH
        try:
            with open(path) as fh:
                data = json.load(fh)
            return cls(data)
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"sensor model {path}: {e}") from None

    def probability(self, view: LabelView) -> float:
        return float(self.p[cell(view)])

    def detect(self, views: Iterable[LabelView], rng: np.random.Generator,
               last: dict | None = None) -> list[dict]:
        """The labels the detector finds among ``views``, with its errors, as
        :class:`schemas.messages.LabelDetection` fields.  ``last`` carries
        each label side's cell and outcome from one frame to the next (the
        caller keeps it; it holds only the sides in view in the last frame).
        Draws a fixed number of random numbers per view, in order."""
        out = []
        now: dict = {}
        for vw in views:
            r, keep = rng.random(), rng.random()
            z = rng.standard_normal(5)
            c = cell(vw)
            key = (vw.landmark, vw.facing)
            prev = last.get(key) if last is not None else None
            if prev is not None and prev[0] == c and keep < self.stick:
                found = prev[1]
            else:
                found = r < self.p[c]
            now[key] = (c, found)
            if not found:
                continue
            hb = bin_of(HEIGHT_EDGES, vw.bar_height_px)
            (mu, su), (mt, st), (mb, sb) = self.noise["u"][hb], self.noise["top"][hb], self.noise["bottom"][hb]
            top = vw.top_v + mt + st * z[1]
            bot = vw.bottom_v + mb + sb * z[2]
            du = mu + su * z[0]
            d = {"code": vw.code, "u": vw.u + du, "v": 0.5 * (top + bot), "top_v": top, "bottom_v": bot,
                 "bar_height_px": bot - top, "bar_width_px": max(0.1, vw.bar_width_px),
                 "cos_view": min(1.0, max(0.0, vw.cos_view + self.cos_bias + self.cos_sd * z[3])),
                 "skew": max(-10.0, min(10.0, vw.skew + self.skew_bias + self.skew_sd * z[4])),
                 "contrast": min(255.0, max(0.0, vw.contrast)), "bars_u": (vw.bars_u[0] + du, vw.bars_u[1] + du)}
            # what LabelDetection would refuse is what the detector cannot report: a sliver, or far off the frame
            if d["bar_height_px"] <= 1.0 or not all(-4096.0 <= d[k] <= 8192.0 for k in ("u", "top_v", "bottom_v")) \
                    or not all(-4096.0 <= x <= 8192.0 for x in d["bars_u"]):
                continue
            out.append(d)
        if last is not None:
            last.clear()
            last.update(now)
        return out
