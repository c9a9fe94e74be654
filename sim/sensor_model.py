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
  the mean and spread of the sheet centre's column and of the bars' top and
  bottom rows, and the spread of its viewing-angle cosine and skew.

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

    @property
    def bar_height_px(self) -> float:
        return self.bottom_v - self.top_v


def _bin(edges: tuple[float, ...], x: float) -> int:
    return max(0, min(len(edges) - 2, bisect.bisect_right(edges, x) - 1))


def cell(view: LabelView) -> tuple[int, int, int, int]:
    """The model's table cell of a view: (framed, visible bin, height bin, cos bin)."""
    return (int(view.framed), _bin(VIS_EDGES, view.visible), _bin(HEIGHT_EDGES, view.bar_height_px),
            _bin(COS_EDGES, view.cos_view))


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
        down = np.array([0.0, 0.0, -1.0])

        def at(x_m: float, y_m: float) -> np.ndarray:
            return tl + r * (x_m * s) + down * (y_m * s)

        xc, yc = 0.5 * L.SHEET_W_M, 0.5 * L.SHEET_H_M
        x_b0, x_b1 = L.QUIET_LEFT_M, L.QUIET_LEFT_M + L.BARS_W_M
        pts = np.array([at(xc, yc), at(xc, L.BARS_Y0_M), at(xc, L.BARS_Y1_M), at(x_b0, yc), at(x_b1, yc),
                        at(x_b0, L.BARS_Y0_M), at(x_b0, L.BARS_Y1_M), at(x_b1, L.BARS_Y0_M), at(x_b1, L.BARS_Y1_M),
                        at(L.SHEET_W_M, L.BARS_Y0_M), at(L.SHEET_W_M, L.BARS_Y1_M)])
        uv, depth = camera.project(pts, cam_x, cam_y, cam_z, yaw, tilt)
        if not np.all(depth > 0.05) or not np.all(np.isfinite(uv)):
            continue
        (u, v), (_, top), (_, bot) = uv[0], uv[1], uv[2]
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
                             float(white * (1.0 - 0.07 / 0.86)), float(vis), framed))
    return out


class SensorModel:
    """The fitted detection probabilities and pixel errors; see the module docstring."""

    def __init__(self, data: dict) -> None:
        self.data = data
        edges = data.get("edges")
        if edges is not None and (tuple(edges.get("height_px", ())) != HEIGHT_EDGES
                                  or tuple(edges.get("cos_view", ())) != COS_EDGES
                                  or tuple(edges.get("visible", ())) != VIS_EDGES):
            raise ValueError("its bins are not this qnav's: fit it again (qnav sensor-model fit)")
        shape = (2, len(VIS_EDGES) - 1, len(HEIGHT_EDGES) - 1, len(COS_EDGES) - 1)
        self.found = np.asarray(data["found"], float).reshape(shape)
        self.seen = np.asarray(data["seen"], float).reshape(shape)
        if np.any(self.found > self.seen) or np.any(self.found < 0):
            raise ValueError("a sensor model's found counts must lie between 0 and its seen counts")
        self.p = self._rates()
        noise = data["noise"]
        self.noise = {k: np.asarray(noise[k], float) for k in ("u", "top", "bottom")}   # (height bins, 2): mean, sd
        for k, a in self.noise.items():
            if a.shape != (len(HEIGHT_EDGES) - 1, 2):
                raise ValueError(f"a sensor model's noise[{k!r}] is {len(HEIGHT_EDGES) - 1} pairs (mean, sd)")
        self.cos_sd = float(noise["cos_sd"])
        self.skew_sd = float(noise["skew_sd"])

    def _rates(self) -> np.ndarray:
        """Each cell's detection rate, backed off to coarser tables where a cell has few samples."""
        f, n = self.found, self.seen
        f3, n3 = f.sum(axis=3), n.sum(axis=3)          # without the viewing angle
        f2, n2 = f3.sum(axis=2), n3.sum(axis=2)        # ... and the height
        with np.errstate(divide="ignore", invalid="ignore"):
            p2 = np.where(n2 > 0, f2 / n2, 0.0)
            p3 = np.where(n3 >= MIN_CELL, f3 / n3, p2[..., None])
            p4 = np.where(n >= MIN_CELL, f / n, p3[..., None])
        return p4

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

    def detect(self, views: Iterable[LabelView], rng: np.random.Generator) -> list[dict]:
        """The labels the detector finds among ``views``, with its errors, as
        :class:`schemas.messages.LabelDetection` fields.  Draws a fixed number
        of random numbers per view, in order."""
        out = []
        for vw in views:
            r = rng.random()
            z = rng.standard_normal(5)
            if r >= self.probability(vw):
                continue
            hb = _bin(HEIGHT_EDGES, vw.bar_height_px)
            (mu, su), (mt, st), (mb, sb) = self.noise["u"][hb], self.noise["top"][hb], self.noise["bottom"][hb]
            top = vw.top_v + mt + st * z[1]
            bot = vw.bottom_v + mb + sb * z[2]
            if bot - top <= 1.0:
                continue
            du = mu + su * z[0]
            out.append({"code": vw.code, "u": vw.u + du, "v": vw.v + 0.5 * ((mt + st * z[1]) + (mb + sb * z[2])),
                        "top_v": top, "bottom_v": bot, "bar_height_px": bot - top,
                        "bar_width_px": max(0.1, vw.bar_width_px),
                        "cos_view": min(1.0, max(0.0, vw.cos_view + self.cos_sd * z[3])),
                        "skew": vw.skew + self.skew_sd * z[4],
                        "contrast": max(0.0, vw.contrast), "bars_u": (vw.bars_u[0] + du, vw.bars_u[1] + du)})
        return out
