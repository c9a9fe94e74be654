"""The simulated robot as a ROS 2 robot (``qnav sim --ros2``).

The same world, wheel odometry, camera and head as the simulated base
(``sim/driver.py``: its parameters, its head's slewing, its frame schedule
and its random draws), but speaking only the ROS 2 topics a real robot
publishes and subscribes, as a robot preset names them (the generic base
with a pan/tilt unit by default): out ``nav_msgs/Odometry`` (the pose
integrated from the noisy wheel odometry; the twist's covariance carries
the odometry's spreads), ``sensor_msgs/Image`` (mono8) or
``CompressedImage`` (JPEG) with its ``CameraInfo``, ``sensor_msgs/JointState``
of the head, the bumpers (a ``HazardDetectionVector`` or one
``std_msgs/Bool`` per bumper); in ``Twist``/``TwistStamped`` on ``cmd_vel``
and the head's command.  Every conversion is :mod:`services.core.ros2_messages`'s.

Clocks:

``lockstep`` (ROS sim time)
    The robot steps once per velocity command it receives: the k-th
    command moves the world from step k-1 to step k (the first one, k = 0,
    moves nothing), then the robot publishes that step's sensors stamped
    k*dt - odometry, joint states and bumpers (the hazard vector too, empty
    when nothing touches) every step, a frame and its camera info on the
    camera's schedule - and, last, ``/clock`` = k*dt.  Commands and head commands are
    served in the order they arrive, on one thread.  So a bridge that sends
    one command a step and waits for the clock sees exactly the
    simulated base's trajectory.
``realtime``
    The robot steps every dt of wall time with the last command, and stops
    when none came for the base's watchdog time, like the simulated base.
"""
from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import deque

from schemas import ros2 as R
from services.core import ros2_messages as M
from services.runtime.service import service_rng
from sim.driver import BaseDriver

log = logging.getLogger("qnav.sim.ros2")


class SimRos2Robot:
    """See the module doc.  ``world``, ``trajectory`` and ``frames`` are what the referee reads."""

    def __init__(self, driver: BaseDriver, preset: R.RobotPreset, ros, *, seed: int, dt: float,
                 clock: str = "lockstep") -> None:
        self.d = driver
        self.world = driver.world
        self.trajectory = driver.trajectory
        self.preset = preset
        self.ros = ros
        self.dt = dt
        self.lockstep = clock == "lockstep"
        self.rng = service_rng(seed, "base")  # the simulated base's generator: the same frames
        self.k = -1
        self.last_now: float | None = None
        self.last_ns: int | None = None
        self.odom_pose = (0.0, 0.0, 0.0)
        self.v = self.w = 0.0
        self.cmd_wall = -1e9
        self.steps = 0
        self.frames = 0
        self.rejected = 0
        self._events: queue.Queue = queue.Queue(maxsize=1024)
        self._stop = threading.Event()
        p, fq = preset, preset.fq
        qos = R.Qos(history=2) if self.lockstep else R.RELIABLE  # lockstep loses nothing (KEEP_ALL blocks)
        sensor = qos if self.lockstep or not p.sensor_qos_best_effort else R.SENSOR_DATA
        self.pub = {"odom": ros.publisher(fq(p.odom.topic), "nav_msgs/msg/Odometry", qos),
                    "camera": ros.publisher(fq(p.camera.topic), p.camera.type, sensor)}
        if p.camera.info_topic:
            self.pub["camera_info"] = ros.publisher(fq(p.camera.info_topic), "sensor_msgs/msg/CameraInfo", qos)
        if p.head is not None:
            self.pub["joint_states"] = ros.publisher(fq(p.head.joint_states), "sensor_msgs/msg/JointState", qos)
        if p.bumpers.topic:
            self.pub["bumpers"] = ros.publisher(fq(p.bumpers.topic), p.bumpers.type, qos)
        else:
            for t in p.bumpers.zones:
                self.pub[f"bumper:{t}"] = ros.publisher(fq(t), p.bumpers.type, qos)
        if self.lockstep:
            self.pub["clock"] = ros.publisher(p.clock_topic, "rosgraph_msgs/msg/Clock", qos)
        ros.subscribe(fq(p.cmd_vel.topic), p.cmd_vel.type, lambda m, i: self._event("cmd", m))
        if p.head is not None:
            ros.subscribe(fq(p.head.command_topic), p.head.command_type, lambda m, i: self._event("head", m))
        self._thread = threading.Thread(target=self._run, name="sim-ros2-robot", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    def _event(self, kind: str, msg) -> None:
        try:
            self._events.put_nowait((kind, msg))
        except queue.Full:
            self.rejected += 1

    # ------------------------------------------------------------ the loop
    def _run(self) -> None:
        try:
            if self.lockstep:
                self._run_lockstep()
            else:
                self._run_realtime()
        except Exception:
            log.exception("the simulated ROS 2 robot failed")

    def _run_lockstep(self) -> None:
        # a step needs its velocity command and, with a head, its head command: topics are not ordered
        # with each other, so each kind waits in its own queue until the step has both
        cmds, heads = deque(), deque()
        while not self._stop.is_set():
            try:
                kind, msg = self._events.get(timeout=0.1)
            except queue.Empty:
                continue
            (heads if kind == "head" else cmds).append(msg)
            while cmds and (heads or self.preset.head is None):
                if heads:
                    self._head(heads.popleft())
                self.v, self.w = M.velocity_from_msg(cmds.popleft())
                self.k += 1
                now = self.k * self.dt
                # the simulated base's step is the difference of its clock's readings (t dt - (t-1) dt), not dt
                self.step(now, 0.0 if self.last_now is None else now - self.last_now)
                self.last_now = now

    def _run_realtime(self) -> None:
        t0 = time.time()
        nxt = time.monotonic()
        last = None
        while not self._stop.is_set():
            while True:
                try:
                    kind, msg = self._events.get_nowait()
                except queue.Empty:
                    break
                if kind == "head":
                    self._head(msg)
                else:
                    self.v, self.w = M.velocity_from_msg(msg)
                    self.cmd_wall = time.monotonic()
            now = time.time()
            live = time.monotonic() - self.cmd_wall <= self.d.p.watchdog_s
            if not live:
                self.v = self.w = 0.0
            self.step(now - t0, 0.0 if last is None else now - last, stamp_ns=time.time_ns())
            last = now
            nxt += self.dt
            time.sleep(max(0.0, nxt - time.monotonic()))

    def _head(self, msg) -> None:
        h = self.preset.head
        got = M.pan_tilt_from_command(msg, (h.pan_joint, h.tilt_joint))
        if got is None or not all(math.isfinite(v) for v in got):
            self.rejected += 1
            return
        pl, tl = math.radians(self.d.p.pan_limit_deg), math.radians(self.d.p.tilt_limit_deg)
        self.d.pan_goal = max(-pl, min(pl, got[0]))
        self.d.tilt_goal = max(-tl, min(tl, got[1]))

    # ------------------------------------------------------------ one step
    def step(self, now: float, dt: float, stamp_ns: int | None = None) -> None:
        """Move the world by ``dt`` with the current command and publish the step's sensors (and clock)."""
        d, p = self.d, self.preset
        ns = int(round(now * 1e9)) if stamp_ns is None else stamp_ns
        twist, sd = (0.0, 0.0, 0.0), None
        bumps = []
        if dt > 0.0:
            d.world.step(dt, self.v, self.w)
            d.trajectory.append(d.world.pose)
            mdx, mdy, myaw, sx, sy, syaw = d.odometry.measure(*d.world.take_true_motion())
            self.odom_pose = M.compose(self.odom_pose, (mdx, mdy, myaw))
            k = p.odom.k_sigma
            span = (ns - self.last_ns) / 1e9 if self.last_ns is not None and ns > self.last_ns else dt
            twist = (mdx / span, mdy / span, myaw / span)  # as a robot does: over its stamps' interval
            sd = (sx / k / span, sy / k / span, syaw / k / span)
            bumps = list(d.world.bumps())
            d.pan = d._slew(d.pan, d.pan_goal, math.radians(d.p.pan_speed_dps), dt)
            d.tilt = d._slew(d.tilt, d.tilt_goal, math.radians(d.p.tilt_speed_dps), dt)
        self.pub["odom"].publish(M.odometry_msg(ns, p.odom_frame, p.base_frame, self.odom_pose, twist, sd))
        self.last_ns = ns
        self._bumpers(ns, bumps)
        if p.head is not None:
            self.pub["joint_states"].publish(M.joint_state_msg(ns, [p.head.pan_joint, p.head.tilt_joint],
                                                               [d.pan, d.tilt]))
        if d.next_frame is None:
            d.next_frame = now
        if now + 1e-9 >= d.next_frame:
            rate = d.p.camera_rate_hz
            d.next_frame = max(d.next_frame + 1.0 / rate, now - 0.5 / rate)
            self._frame(ns, now)
        self.steps += 1
        if "clock" in self.pub:
            self.pub["clock"].publish(M.clock_msg(ns))

    def _bumpers(self, ns: int, bumps) -> None:
        p = self.preset
        zones = p.bumpers.zones
        hit = []
        for b in bumps:
            same_side = {z: v for z, v in zones.items() if v.side == b.side} or zones
            hit.append(M.nearest_zone(b.x_ego, b.y_ego, same_side))
        if p.bumpers.topic:
            if hit or self.lockstep:  # in lockstep every step, empty when nothing touches: the bridge waits for it
                self.pub["bumpers"].publish(M.hazard_vector_msg(ns, p.base_frame, hit))
        else:
            for z in zones:
                self.pub[f"bumper:{z}"].publish(M.bool_msg(z in hit))

    def _frame(self, ns: int, now: float) -> None:
        d, p = self.d, self.preset
        x, y, yaw = d.world.pose
        from schemas import label as L

        img = d.camera.render(x, y, L.CAMERA_HEIGHT, yaw + d.pan, d.tilt, d.landmarks, d.occluders, rng=self.rng,
                              light=d.light(now))
        d.frames += 1
        self.frames += 1
        if p.camera.type == "sensor_msgs/msg/CompressedImage":
            self.pub["camera"].publish(M.compressed_image_msg(ns, p.camera.frame_id, img))
        else:
            self.pub["camera"].publish(M.image_msg(ns, p.camera.frame_id, img))
        if "camera_info" in self.pub:
            ci = d.camera.intrinsics
            h, w = img.shape
            self.pub["camera_info"].publish(M.camera_info_msg(ns, p.camera.frame_id, w, h, ci.fx, ci.fx, ci.cx,
                                                              ci.cy))  # square pixels
