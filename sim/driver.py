"""The simulated robot base: the only part of a run that knows the truth.

It speaks exactly the topics a real robot driver would: it takes velocity
commands (``pilot/cmd_vel``) and camera head commands
(``vision/camera_cmd``) and publishes fuzzy wheel odometry, bumper
contacts, the camera head's state and grayscale camera frames.  If no
motion command arrives for the watchdog period the base stops by itself.
The camera pans and tilts at a finite speed within the Pioneer 2 AT
pan-tilt unit's limits (paper 6.1).
"""
from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas import label as L
from schemas.messages import (BumperContact, CameraCommand, CameraFrameHeader, CameraState, LabelDetection,
                              LabelDetections, MotionCommand, Odometry)
from services.core.fuzzy import Fuzzy
from services.runtime.service import Context, Service
from sim.camera import box_walls
from sim.sensor_model import SensorModel, label_views


class DriverParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    watchdog_s: float = Field(default=0.3, gt=0, description="stop the base when no command came for this long")
    camera_rate_hz: float = Field(default=10.0, gt=0, le=100, description="frames per second")
    pan_speed_dps: float = Field(default=120.0, gt=0, description="pan speed of the head, deg/s")
    tilt_speed_dps: float = Field(default=90.0, gt=0, description="tilt speed of the head, deg/s")
    pan_limit_deg: float = Field(default=L.PAN_LIMIT_DEG, gt=0, le=180, description="the head pans within +-this")
    tilt_limit_deg: float = Field(default=L.TILT_LIMIT_DEG, gt=0, le=90, description="... and tilts within +-this")
    light_amplitude: float = Field(default=0.15, ge=0, le=0.6, description="slow variation of the room light")
    light_period_s: float = Field(default=45.0, gt=0)
    camera: Literal["render", "model"] = Field(
        default="render", description="render: grayscale frames on base/frame for Vision to search; model: the fast "
        "sensor mode, the labels the detector would find (sim/sensor_model.py) on base/labels, no pixels")
    sensor_model: str | None = Field(default=None, max_length=4096,
                                     description="the model's file (None: sim/sensor_model.json)")


class BaseDriver(Service):
    name = "base"
    inputs = ("pilot/cmd_vel", "vision/camera_cmd")
    outputs = ("odom", "bumper", "camera_state", "frame", "labels")
    period = None  # every tick
    Params = DriverParams

    def __init__(self, world, camera, odometry, scenario, params=None) -> None:
        super().__init__(params)
        self.world = world
        self.camera = camera
        self.odometry = odometry
        self.landmarks = [(lm.code, lm.x, lm.y, lm.scale, lm.label_z) for lm in scenario.landmarks]
        self.occluders = [(w.x1, w.y1, w.x2, w.y2, w.height) for w in scenario.walls]
        for b in scenario.boxes:
            self.occluders.extend(box_walls(b.x, b.y, b.w, b.h, b.height))
        self.cmd: MotionCommand | None = None
        self.cmd_time = -1e9
        self.pan = self.tilt = 0.0
        self.pan_goal = self.tilt_goal = 0.0
        self.last_now: float | None = None
        self.next_frame: float | None = None
        self.trajectory: list[tuple[float, float, float]] = [world.pose]
        self.frames = 0
        self.sensor = None
        self._last_labels: dict = {}   # the sensor model's outcome per label side in view in the last frame
        self._load_sensor()

    def _load_sensor(self) -> None:
        """The fast sensor mode's model, when ``camera`` is ``model``."""
        if self.p.camera == "model":
            self.sensor = SensorModel.load(self.p.sensor_model)
        else:
            self.sensor = None

    @property
    def camera_mode(self) -> str:
        """The camera the frames come from now: ``render`` or ``model``."""
        return "model" if self.sensor is not None else "render"

    def on_params_changed(self, ctx: Context, name: str) -> None:
        if name in ("camera", "sensor_model"):
            self._load_sensor()

    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, MotionCommand):
            self.cmd, self.cmd_time = msg, ctx.now
        elif isinstance(msg, CameraCommand):
            pl, tl = math.radians(self.p.pan_limit_deg), math.radians(self.p.tilt_limit_deg)
            self.pan_goal = max(-pl, min(pl, msg.pan))
            self.tilt_goal = max(-tl, min(tl, msg.tilt))

    def _slew(self, cur: float, goal: float, rate: float, dt: float) -> float:
        step = rate * dt
        return goal if abs(goal - cur) <= step else cur + math.copysign(step, goal - cur)

    def on_tick(self, ctx: Context) -> None:
        now = ctx.now
        dt = 0.0 if self.last_now is None else now - self.last_now
        self.last_now = now
        if dt > 0.0:
            live = self.cmd is not None and now - self.cmd_time <= self.p.watchdog_s + 1e-9
            v, w = (self.cmd.v, self.cmd.w) if live else (0.0, 0.0)
            self.world.step(dt, v, w)
            self.trajectory.append(self.world.pose)
            # the true motion in the previous body frame, and what the encoders make of it
            mdx, mdy, myaw, sx, sy, syaw = self.odometry.measure(*self.world.take_true_motion())
            ctx.publish("odom", Odometry, dx=Fuzzy.around(mdx, sx).to_msg(), dy=Fuzzy.around(mdy, sy).to_msg(),
                        dyaw=Fuzzy.around(myaw, syaw).to_msg(), dt=dt)
            for b in self.world.bumps():
                ctx.publish("bumper", BumperContact, side=b.side, x=max(-2.0, min(2.0, b.x_ego)),
                            y=max(-2.0, min(2.0, b.y_ego)))
            self.pan = self._slew(self.pan, self.pan_goal, math.radians(self.p.pan_speed_dps), dt)
            self.tilt = self._slew(self.tilt, self.tilt_goal, math.radians(self.p.tilt_speed_dps), dt)
        ctx.publish("camera_state", CameraState, pan=self.pan, tilt=self.tilt)
        if self.next_frame is None:
            self.next_frame = now
        if now + 1e-9 >= self.next_frame:
            # on a real-time clock a late frame does not make the next ones come sooner
            self.next_frame = max(self.next_frame + 1.0 / self.p.camera_rate_hz, now - 0.5 / self.p.camera_rate_hz)
            self._publish_frame(ctx)

    def light(self, t: float) -> float:
        return 1.0 + self.p.light_amplitude * math.sin(2.0 * math.pi * t / self.p.light_period_s)

    def _publish_frame(self, ctx: Context) -> None:
        x, y, yaw = self.world.pose
        if self.sensor is not None:
            self._publish_labels(ctx, x, y, yaw)
            return
        img = self.camera.render(x, y, L.CAMERA_HEIGHT, yaw + self.pan, self.tilt, self.landmarks, self.occluders,
                                 rng=ctx.rng, light=self.light(ctx.now))
        self.frames += 1
        ctx.publish("frame", CameraFrameHeader, payload=img.tobytes(), width=img.shape[1], height=img.shape[0],
                    pan=self.pan, tilt=self.tilt, hfov=math.radians(self.camera.intrinsics.hfov_deg))

    def _publish_labels(self, ctx: Context, x: float, y: float, yaw: float) -> None:
        """The fast sensor mode: the labels the detector would find in this frame, from the truth."""
        views = label_views(self.camera, x, y, L.CAMERA_HEIGHT, yaw + self.pan, self.tilt, self.landmarks,
                            self.occluders, light=self.light(ctx.now))
        found = self.sensor.detect(views, ctx.rng, self._last_labels)
        self.frames += 1
        ctx.publish("labels", LabelDetections, width=self.camera.width, height=self.camera.height, pan=self.pan,
                    tilt=self.tilt, hfov=math.radians(self.camera.intrinsics.hfov_deg),
                    detections=tuple(LabelDetection(**d) for d in found))
