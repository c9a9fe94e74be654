"""The Vision system (paper sections 4.2 and 6.2) as a service.

It offers the camera service: the Coordinator engages it with the winning
look(pan, tilt), which it sends to the camera head.  It finds the bar-coded
labels in every grayscale frame (:mod:`services.vision.detector`), turns
them into fuzzy egocentric sightings, and reports a landmark only once it
has been recognised with the same code in ``confirmations`` frames running
(the paper's guard against misidentification).  It does not bid.
"""
from __future__ import annotations

import math

import numpy as np
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas import label as L
from schemas.messages import CameraCommand, CameraFrameHeader, Decision, LabelDetections, LandmarkSighting, Sightings
from services.core.fuzzy import imprecision
from services.core.robot import label_scale, label_scales_field
from services.runtime.service import Context, Service
from services.vision import detector as D


class VisionParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    confirmations: int = Field(default=2, ge=1, le=20,
                               description="a code must be seen in this many of the last confirmations+1 frames")
    max_range: float = Field(default=3.0, gt=0, description="report landmarks within this distance, m")
    max_range_large: float = Field(default=8.0, gt=0, description="... and large (scale >= 1.5) ones within this")
    label_scales: dict[str, float] = label_scales_field()
    thresholds: tuple[int, ...] = Field(default=D.DetectorParams().thresholds, min_length=1)
    robust: Literal["auto", "on", "off"] = Field(
        default="auto", description="a real camera's mode: second chances for labels under uneven light or glare, "
        "and a distance that widens with how poor the image is; auto: on for frames that carry their camera's "
        "intrinsics (a real camera, qnav camera), off for the simulator's")


class Vision(Service):
    name = "vision"
    inputs = ("base/frame", "base/labels", "coordinator/decision")
    outputs = ("sightings", "camera_cmd")
    period = 1.0  # nothing periodic but the status
    Params = VisionParams

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self._build_params()
        self.confirmer = D.Confirmer(required=self.p.confirmations, window=self.p.confirmations + 1)
        self.frames = 0
        self._K: L.CameraIntrinsics | None = None
        self._K_key: tuple | None = None

    def _build_params(self) -> None:
        self.det_params = D.DetectorParams(thresholds=tuple(self.p.thresholds))
        self.range_params = D.RangeParams(max_range=self.p.max_range, max_range_large=self.p.max_range_large)
        # a real camera's (see ``robust``)
        self.det_params_real = D.DetectorParams(thresholds=tuple(self.p.thresholds), robust=True)
        self.range_params_real = D.RangeParams(max_range=self.p.max_range, max_range_large=self.p.max_range_large,
                                               quality_spread=True)

    def on_params_changed(self, ctx: Context, name: str) -> None:
        if name in ("thresholds", "max_range", "max_range_large"):
            self._build_params()

    def scale_of(self, code: int) -> float:
        return label_scale(self.p.label_scales, code)

    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, CameraFrameHeader):
            self.on_frame(ctx, msg, payload)
        elif isinstance(msg, LabelDetections):
            self.on_labels(ctx, msg)
        elif isinstance(msg, Decision) and msg.resource == "camera" and msg.action is not None:
            ctx.publish("camera_cmd", CameraCommand, pan=msg.action.pan, tilt=msg.action.tilt)

    def on_frame(self, ctx: Context, hdr: CameraFrameHeader, payload: bytes | None) -> None:
        n = hdr.width * hdr.height
        if payload is None or len(payload) != n:
            ctx.reject(f"{ctx.robot}/base/frame", hdr.sender, "bad_frame_size",
                       f"{0 if payload is None else len(payload)} bytes for {hdr.width}x{hdr.height}")
            return
        img = np.frombuffer(payload, dtype=np.uint8).reshape(hdr.height, hdr.width)
        # the frame's own intrinsics (a calibrated camera's, or the simulated one's from hfov)
        kk = (hdr.width, hdr.height, hdr.hfov, hdr.fx, hdr.fy, hdr.cx, hdr.cy)
        if kk != self._K_key:
            self._K, self._K_key = hdr.intrinsics(), kk
        K = self._K
        self.frames += 1
        real = self.p.robust == "on" or (self.p.robust == "auto" and hdr.fx is not None)
        dp, rp = (self.det_params_real, self.range_params_real) if real else (self.det_params, self.range_params)
        found = D.sightings(D.detect(img, dp), K, hdr.pan, hdr.tilt, self.scale_of, rp)
        self._report(ctx, found, K, hdr.pan, hdr.tilt)

    def on_labels(self, ctx: Context, msg: LabelDetections) -> None:
        """Labels a camera found itself (a smart camera, or the simulator's
        fast sensor mode): ranged, confirmed and reported as Vision's own."""
        kk = (msg.width, msg.height, msg.hfov, None, None, None, None)
        if kk != self._K_key:
            self._K, self._K_key = msg.intrinsics(), kk
        K = self._K
        self.frames += 1
        dets = [D.Detection(code=d.code, u=d.u, v=d.v, bar_height_px=d.bar_height_px, bar_width_px=d.bar_width_px,
                            threshold_count=len(self.det_params.thresholds), top_v=d.top_v, bottom_v=d.bottom_v,
                            cos_view=d.cos_view, skew=d.skew, contrast=d.contrast, bars_u=d.bars_u)
                for d in msg.detections]
        self._report(ctx, D.sightings(dets, K, msg.pan, msg.tilt, self.scale_of, self.range_params), K,
                     msg.pan, msg.tilt)

    def _report(self, ctx: Context, found, K: L.CameraIntrinsics, pan: float, tilt: float) -> None:
        out = []
        for s in self.confirmer.update(found):
            det = s.detection
            el = math.atan(D.elevation_tan(K, det.u, det.v, tilt))
            out.append(LandmarkSighting(code=s.code, distance=s.distance.to_msg(), heading=s.heading.to_msg(),
                                        source="vision", imprecision=min(1.0, imprecision(s.distance, s.heading)),
                                        elevation=el))
        ctx.publish("sightings", Sightings, sightings=tuple(out), pan=pan, tilt=tilt)

    def status_extra(self) -> dict[str, int]:
        return {"frames": self.frames}
