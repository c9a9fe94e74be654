"""The ROS 2 base bridge: a ROS 2 robot in the place of the simulated base.

It is the ``base`` of the qnav graph, as ``sim/driver.py`` is in the
simulator: it takes the Pilot's motion commands (``pilot/cmd_vel``) and
Vision's head commands (``vision/camera_cmd``) and publishes the fuzzy
odometry, bumper contacts, the head's state and the camera frames
(``base/odom``, ``base/bumper``, ``base/camera_state``, ``base/frame``), all
from and to a ROS 2 robot's topics, named in a robot preset
(:class:`schemas.ros2.RobotPreset`).  Nothing above it notices.

This class has no transport: it is given a ``ros`` port (``send(role,
msg)``, ``take()``, ``wait_clock(ns, timeout)``) that
:mod:`services.ros2_bridge.runtime` binds to a ROS 2 node over Zenoh, and a
test binds to lists.  Every ROS message is built and read by
:mod:`services.core.ros2_messages`.

Motion: at every step (20 Hz) it sends the configured ``Twist`` or
``TwistStamped``: the last motion command's velocities, limited to the
preset's, while that command is younger than the dead-man time (0.3 s),
and a zero command after that, as the simulated base's watchdog does; it
sends a zero when it stops (a Nav2 lifecycle node's deactivate does the same).

Odometry: the motion between two consecutive ``nav_msgs/Odometry`` poses,
in the earlier pose's frame, as a fuzzy number per axis whose spread is
``k_sigma`` standard deviations, from the twist's covariance times the
interval (``spreads: covariance``, falling back to the model when a
message's covariance is all zero) or from the preset's noise model.

Lockstep (ROS sim time): at tick t the bridge sends the step's head
command (the last goal) and velocity command; a simulated robot steps once
per command and publishes the step's sensors, then its ``/clock`` (see
``sim/ros2_robot.py``).  The bridge reports the step done only when it holds
every stream of the step: the clock at t*dt, and the step's sample of each
stream the robot publishes every step (odometry, the head's joint states,
the bumpers) and, on the camera's schedule (``camera.lockstep_rate_hz``, the
simulated base's), its frame and camera info.  Topics are not ordered with
each other (rmw_zenoh delivers each subscription on its own), so waiting for
the clock alone let a step's odometry or frame slip into the next step.
Then it publishes what came in the simulated base's order: odometry,
bumpers, the head's state, the frame.  So lockstep time crosses the ROS 2
boundary as ROS sim time does, and the trial is the in-process one.

Bad input: a ROS message that cannot be converted (an unknown encoding, a
non-finite pose, a picture larger than qnav's limit) is dropped and counted
in the status (``ros_rejects`` and the node's rejects), never a crash.
"""
from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from schemas import ros2 as R
from schemas.messages import MAX_FRAME_PIXELS, BumperContact, CameraCommand, CameraFrameHeader, CameraState, \
    MotionCommand, Odometry
from services.core import ros2_messages as M
from services.core.fuzzy import Fuzzy
from services.runtime.service import Context, Service

PI = math.pi
# the order a step's samples are handled in (then as they came): the head's joints and the camera's
# intrinsics before the frames taken with them; odometry, bumpers, the head's state, frames as the simulated base
_RANK = {"clock": 0, "odom": 1, "joint_states": 1, "camera_info": 1, "camera": 3}


class BridgeParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    clock_wait_s: float = Field(default=10.0, gt=0, le=300,
                                description="lockstep: how long a step waits for the robot's /clock and sensors")


class Ros2Bridge(Service):
    name = "base"
    inputs = ("pilot/cmd_vel", "vision/camera_cmd")
    outputs = ("odom", "bumper", "camera_state", "frame")
    period = None  # every step
    Params = BridgeParams

    def __init__(self, preset: R.RobotPreset, ros, params=None, *, lockstep: bool = False) -> None:
        super().__init__(params)
        self.preset = preset
        self.ros = ros
        self.lockstep = lockstep
        self.cmd: MotionCommand | None = None
        self.cmd_time = -1e9
        self.prev_odom: tuple[int, tuple[float, float, float]] | None = None
        self.pan = self.tilt = 0.0
        self.head_seen = preset.head is None  # a fixed camera looks ahead
        self.intrinsics: tuple[int, int, float, float, float, float] | None = None
        self.last_frame_ns: int | None = None
        self.counts = {"ros_in": 0, "ros_out": 0, "ros_rejects": 0, "odom_resets": 0, "step_waits_missed": 0}
        self.head_goal = (0.0, 0.0)
        # lockstep: the streams the robot publishes every step, and the camera's schedule
        self.every_step = ["odom", *(["joint_states"] if preset.head is not None else []),
                           *(["bumpers"] if preset.bumpers.topic else [f"bumper:{z}" for z in preset.bumpers.zones])]
        self.steps = 0
        self.frames_due = 0
        self.next_frame: float | None = None

    # ------------------------------------------------------------ qnav side
    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, MotionCommand):
            self.cmd, self.cmd_time = msg, ctx.now
        elif isinstance(msg, CameraCommand) and self.preset.head is not None:
            h = self.preset.head
            pl, tl = math.radians(h.pan_limit_deg), math.radians(h.tilt_limit_deg)
            self.head_goal = max(-pl, min(pl, msg.pan)), max(-tl, min(tl, msg.tilt))
            if not self.lockstep:
                self._send_head(ctx)

    def _send_head(self, ctx: Context) -> None:
        h = self.preset.head
        self._send("head_cmd", M.head_command_msg(h.command_type, self._ns(ctx), (h.pan_joint, h.tilt_joint),
                                                  *self.head_goal, h.move_time_s))

    def velocity(self, now: float) -> tuple[float, float]:
        """What the base is told now: the live command, limited, or zero (the dead-man)."""
        c = self.preset.cmd_vel
        if self.cmd is None or now - self.cmd_time > c.deadman_s + 1e-9:
            return 0.0, 0.0
        return max(-c.max_v, min(c.max_v, self.cmd.v)), max(-c.max_w, min(c.max_w, self.cmd.w))

    def on_tick(self, ctx: Context) -> None:
        v, w = self.velocity(ctx.now)
        c = self.preset.cmd_vel
        if self.lockstep and self.preset.head is not None:
            self._send_head(ctx)  # one head command and one velocity command a step: the robot steps on both
        self._send("cmd_vel", M.velocity_msg(c.type, self._ns(ctx), self.preset.base_frame, v, w))
        if self.lockstep:
            missing = self.ros.wait_step(self._ns(ctx), self.step_streams(ctx.now), self.p.clock_wait_s)
            if missing:
                self.counts["step_waits_missed"] += 1
                ctx.log.error("step %.3f s: no %s from the robot within %.1f s", ctx.now, ", ".join(missing),
                              self.p.clock_wait_s)
        state_sent = False
        for role, msg in sorted(self.ros.take(), key=lambda m: _RANK.get(m[0], 2)):
            if role == "camera" and not state_sent:
                ctx.publish("camera_state", CameraState, pan=self.pan, tilt=self.tilt)
                state_sent = True
            self.counts["ros_in"] += 1
            try:
                self._from_ros(ctx, role, msg)
            except (ValueError, ArithmeticError, AttributeError, TypeError, IndexError) as e:
                self.counts["ros_rejects"] += 1
                ctx.reject(f"ros2:{role}", "ros2", "bad_ros_message", f"{type(e).__name__}: {e}")
        if not state_sent:
            ctx.publish("camera_state", CameraState, pan=self.pan, tilt=self.tilt)

    def step_streams(self, now: float) -> dict[str, int]:
        """Lockstep: how many samples of each stream the robot has published once this step is done - one a
        step of each every-step stream, and the frames (with their camera info) of the camera's schedule so
        far, which is the simulated base's (``sim/driver.py``: the first at the first step, then every
        1/rate)."""
        self.steps += 1
        if self.next_frame is None:
            self.next_frame = now
        if now + 1e-9 >= self.next_frame:
            rate = self.preset.camera.lockstep_rate_hz
            self.next_frame = max(self.next_frame + 1.0 / rate, now - 0.5 / rate)
            self.frames_due += 1
        need = {role: self.steps for role in self.every_step}
        need["camera"] = self.frames_due
        if self.preset.camera.info_topic:
            need["camera_info"] = self.frames_due
        return need

    def stop(self, ctx: Context) -> None:
        c = self.preset.cmd_vel
        self._send("cmd_vel", M.velocity_msg(c.type, self._ns(ctx), self.preset.base_frame, 0.0, 0.0))

    def status_extra(self) -> dict[str, int]:
        return dict(self.counts)

    # ------------------------------------------------------------ ROS side
    def _ns(self, ctx: Context) -> int:
        return int(round(ctx.now * 1e9))

    def _send(self, role: str, msg) -> None:
        self.ros.send(role, msg)
        self.counts["ros_out"] += 1

    def _from_ros(self, ctx: Context, role: str, msg) -> None:
        if role == "odom":
            self._odometry(ctx, msg)
        elif role == "joint_states":
            h = self.preset.head
            got = M.joints_from_state(msg, (h.pan_joint, h.tilt_joint))
            if h.pan_joint in got:
                self.pan = max(-PI, min(PI, got[h.pan_joint]))
            if h.tilt_joint in got:
                self.tilt = max(-PI / 2, min(PI / 2, got[h.tilt_joint]))
            self.head_seen = self.head_seen or bool(got)
        elif role == "camera_info":
            self.intrinsics = M.intrinsics_from_camera_info(msg)
        elif role == "camera":
            self._frame(ctx, msg)
        elif role == "bumpers":
            zones = self.preset.bumpers.zones
            for f in M.bump_frames_from_hazards(msg):
                if f in zones:
                    self._bump(ctx, zones[f])
        elif role.startswith("bumper:"):
            if bool(msg.data):
                self._bump(ctx, self.preset.bumpers.zones[role.partition(":")[2]])
        elif role == "clock":
            pass  # the port keeps the clock

    def _bump(self, ctx: Context, zone: R.BumperZone) -> None:
        ctx.publish("bumper", BumperContact, side=zone.side, x=zone.x, y=zone.y)

    def _odometry(self, ctx: Context, msg) -> None:
        stamp, pose = M.pose_from_odometry(msg)
        if not all(math.isfinite(v) for v in pose):
            raise ValueError(f"odometry pose {pose} is not finite")
        prev, self.prev_odom = self.prev_odom, (stamp, pose)
        o = self.preset.odom
        if prev is None:
            return
        dt = (stamp - prev[0]) / 1e9
        if dt <= 0.0 or dt > o.max_gap_s:
            self.counts["odom_resets"] += 1  # a clock jump or a long gap: a new reference, never a jump
            return
        dx, dy, dyaw = M.relative_motion(prev[1], pose)
        sd = M.twist_sd_from_odometry(msg) if o.spreads == "covariance" else None
        if sd is not None:
            sx, sy, syaw = (o.k_sigma * s * dt for s in sd)
        else:
            d, a = math.hypot(dx, dy), abs(dyaw)
            sxy = o.sd_floor + o.sd_per_metre * d + o.sd_per_radian * a
            sx = sy = o.k_sigma * sxy
            syaw = o.k_sigma * (o.sd_floor + o.yaw_sd_per_radian * a + o.yaw_sd_per_metre * d)
        ctx.publish("odom", Odometry, dx=Fuzzy.around(dx, sx).to_msg(), dy=Fuzzy.around(dy, sy).to_msg(),
                    dyaw=Fuzzy.around(dyaw, syaw).to_msg(), dt=dt)

    def _frame(self, ctx: Context, msg) -> None:
        stamp = M.time_ns(msg.header.stamp)
        gap = 1e9 / self.preset.camera.max_rate_hz
        if self.last_frame_ns is not None and 0 <= stamp - self.last_frame_ns < gap - 1e6:
            return  # faster than qnav wants: skipped
        if self.preset.camera.type == "sensor_msgs/msg/CompressedImage":
            img = M.mono8_from_compressed(msg, MAX_FRAME_PIXELS)
        else:
            if int(msg.width) * int(msg.height) > MAX_FRAME_PIXELS:
                raise ValueError(f"a {msg.width}x{msg.height} image, more than {MAX_FRAME_PIXELS} pixels")
            img = M.mono8_from_image(msg)
        h, w = img.shape
        K = {}
        if self.intrinsics is not None and self.intrinsics[:2] == (w, h):
            # the CameraInfo's rectified camera matrix, as Vision uses a calibrated camera's
            _, _, fx, fy, cx, cy = self.intrinsics
            hfov, K = M.hfov(w, fx), dict(fx=fx, fy=fy, cx=cx, cy=cy)
        else:
            hfov = math.radians(self.preset.camera.hfov_deg)
        self.last_frame_ns = stamp
        ctx.publish("frame", CameraFrameHeader, payload=img.tobytes(), width=w, height=h, pan=self.pan,
                    tilt=self.tilt, hfov=hfov, **K)
