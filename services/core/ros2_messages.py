"""Every conversion between ROS 2 messages and qnav's values, in one module.

Pure functions (pyrobosim's ``ros_conversions`` style): no transport, no
state.  The ROS 2 bridge (``services/ros2_bridge``) reads a robot's
messages with the ``*_from_*`` functions and writes its commands with the
``*_msg`` ones; the simulator as a ROS 2 robot (``sim/ros2_robot.py``) does
the reverse with the same functions, so both sides of the boundary agree by
construction.  Messages are ``rosbags`` dataclasses of the typestore in
:mod:`schemas.ros2`; :func:`encode` and :func:`decode` turn them into CDR.

Conventions (REP 103, REP 105): metres, radians, seconds; x forward, y
left, yaw counter-clockwise; odometry in ``odom``, the robot in ``base_link``;
stamps are ROS ``builtin_interfaces/Time`` (integer seconds and nanoseconds).
"""
from __future__ import annotations

import math

import numpy as np

from schemas.ros2 import HAZARD_BUMP, typestore
from services.core.fuzzy import wrap_atan2


def T(ros_type: str):
    """The rosbags class of a ROS type."""
    return typestore().types[ros_type]


def encode(msg, ros_type: str) -> bytes:
    """A message as CDR (little-endian, with its encapsulation header)."""
    return bytes(typestore().serialize_cdr(msg, ros_type))


def decode(data: bytes, ros_type: str):
    """A CDR payload as a message; raises on a malformed one (the caller drops and counts it)."""
    return typestore().deserialize_cdr(data, ros_type)


# ------------------------------------------------------------------ time
def time_msg(ns: int):
    ns = int(ns)
    return T("builtin_interfaces/msg/Time")(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def time_ns(t) -> int:
    return int(t.sec) * 1_000_000_000 + int(t.nanosec)


def header(ns: int, frame_id: str):
    return T("std_msgs/msg/Header")(stamp=time_msg(ns), frame_id=frame_id)


def clock_msg(ns: int):
    return T("rosgraph_msgs/msg/Clock")(clock=time_msg(ns))


def clock_from_msg(msg) -> int:
    return time_ns(msg.clock)


# ------------------------------------------------------------------ odometry
def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    return 0.0, 0.0, math.sin(yaw / 2.0), math.cos(yaw / 2.0)


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    """The yaw of an orientation (about z; roll and pitch are ignored: a ground robot)."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def compose(pose: tuple[float, float, float], motion: tuple[float, float, float]) -> tuple[float, float, float]:
    """Apply an egocentric motion (dx, dy, dyaw) to a pose (x, y, yaw)."""
    x, y, a = pose
    dx, dy, da = motion
    c, s = math.cos(a), math.sin(a)
    return x + c * dx - s * dy, y + s * dx + c * dy, wrap_atan2(a + da)


def relative_motion(p0: tuple[float, float, float], p1: tuple[float, float, float]) -> tuple[float, float, float]:
    """The motion from pose p0 to pose p1, in p0's frame."""
    x0, y0, a0 = p0
    x1, y1, a1 = p1
    c, s = math.cos(a0), math.sin(a0)
    dx, dy = x1 - x0, y1 - y0
    return c * dx + s * dy, -s * dx + c * dy, wrap_atan2(a1 - a0)


def odometry_msg(ns: int, odom_frame: str, base_frame: str, pose: tuple[float, float, float],
                 twist: tuple[float, float, float], twist_sd: tuple[float, float, float] | None = None):
    """nav_msgs/Odometry: ``pose`` (x, y, yaw) in ``odom_frame``, ``twist`` (vx, vy, wz) in ``base_frame``;
    ``twist_sd`` the standard deviations of the twist (its covariance's diagonal; else unknown, all zero)."""
    P = T
    q = yaw_quaternion(pose[2])
    pcov = np.zeros(36, dtype=np.float64)
    tcov = np.zeros(36, dtype=np.float64)
    if twist_sd is not None:
        tcov[0], tcov[7], tcov[35] = (s * s for s in twist_sd)
    return P("nav_msgs/msg/Odometry")(
        header=header(ns, odom_frame), child_frame_id=base_frame,
        pose=P("geometry_msgs/msg/PoseWithCovariance")(
            pose=P("geometry_msgs/msg/Pose")(position=P("geometry_msgs/msg/Point")(x=pose[0], y=pose[1], z=0.0),
                                             orientation=P("geometry_msgs/msg/Quaternion")(x=q[0], y=q[1], z=q[2],
                                                                                           w=q[3])),
            covariance=pcov),
        twist=P("geometry_msgs/msg/TwistWithCovariance")(
            twist=twist_msg(twist[0], twist[2], vy=twist[1]), covariance=tcov))


def pose_from_odometry(msg) -> tuple[int, tuple[float, float, float]]:
    """``(stamp ns, (x, y, yaw))`` of an Odometry."""
    p = msg.pose.pose
    o = p.orientation
    return time_ns(msg.header.stamp), (float(p.position.x), float(p.position.y),
                                       quaternion_yaw(o.x, o.y, o.z, o.w))


def twist_sd_from_odometry(msg) -> tuple[float, float, float] | None:
    """The twist's standard deviations (vx, vy, wz) from its covariance; None when it gives none (all zero)."""
    c = msg.twist.covariance
    var = (float(c[0]), float(c[7]), float(c[35]))
    if not all(math.isfinite(v) and v >= 0.0 for v in var) or not any(var):
        return None
    return tuple(math.sqrt(v) for v in var)


# ------------------------------------------------------------------ velocity
def twist_msg(v: float, w: float, vy: float = 0.0):
    V = T("geometry_msgs/msg/Vector3")
    return T("geometry_msgs/msg/Twist")(linear=V(x=float(v), y=float(vy), z=0.0), angular=V(x=0.0, y=0.0, z=float(w)))


def twist_stamped_msg(ns: int, frame_id: str, v: float, w: float):
    return T("geometry_msgs/msg/TwistStamped")(header=header(ns, frame_id), twist=twist_msg(v, w))


def velocity_msg(ros_type: str, ns: int, frame_id: str, v: float, w: float):
    """The configured velocity command: a Twist, or a TwistStamped in ``frame_id``."""
    if ros_type == "geometry_msgs/msg/TwistStamped":
        return twist_stamped_msg(ns, frame_id, v, w)
    return twist_msg(v, w)


def velocity_from_msg(msg) -> tuple[float, float]:
    """``(v, w)`` of a Twist or a TwistStamped."""
    t = getattr(msg, "twist", msg)
    return float(t.linear.x), float(t.angular.z)


# ------------------------------------------------------------------ camera
ENCODINGS = ("mono8", "rgb8", "bgr8")


def image_msg(ns: int, frame_id: str, mono8: np.ndarray):
    """sensor_msgs/Image, mono8, from an ``(h, w)`` uint8 array."""
    h, w = mono8.shape
    return T("sensor_msgs/msg/Image")(header=header(ns, frame_id), height=h, width=w, encoding="mono8",
                                      is_bigendian=0, step=w, data=np.ascontiguousarray(mono8, np.uint8).reshape(-1))


def mono8_from_image(msg) -> np.ndarray:
    """An ``(h, w)`` uint8 grayscale array from a mono8, rgb8 or bgr8 Image (ValueError for others or a bad size)."""
    enc = str(msg.encoding).lower()
    if enc not in ENCODINGS:
        raise ValueError(f"image encoding {msg.encoding!r} (qnav reads {', '.join(ENCODINGS)})")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    ch = 1 if enc == "mono8" else 3
    data = np.asarray(msg.data, dtype=np.uint8)
    if h <= 0 or w <= 0 or step < w * ch or data.size < step * h:
        raise ValueError(f"image of {w}x{h} {enc}, step {step}, has {data.size} bytes")
    img = data[:step * h].reshape(h, step)[:, :w * ch]
    if ch == 1:
        return np.ascontiguousarray(img)
    px = img.reshape(h, w, 3).astype(np.float32)
    r, g, b = (px[..., 0], px[..., 1], px[..., 2]) if enc == "rgb8" else (px[..., 2], px[..., 1], px[..., 0])
    return np.clip(np.rint(0.299 * r + 0.587 * g + 0.114 * b), 0, 255).astype(np.uint8)  # ITU-R BT.601, as OpenCV


def compressed_image_msg(ns: int, frame_id: str, mono8: np.ndarray, quality: int = 90):
    import cv2

    ok, buf = cv2.imencode(".jpg", mono8, [int(cv2.IMWRITE_JPEG_QUALITY), int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return T("sensor_msgs/msg/CompressedImage")(header=header(ns, frame_id), format="jpeg",
                                                data=np.frombuffer(buf.tobytes(), np.uint8))


def mono8_from_compressed(msg, max_pixels: int) -> np.ndarray:
    """A JPEG CompressedImage as grayscale; ValueError for another format, a bad or too large picture."""
    import cv2

    fmt = str(msg.format).lower()
    if "jpeg" not in fmt and "jpg" not in fmt:
        raise ValueError(f"compressed image format {msg.format!r} (qnav reads JPEG)")
    data = np.asarray(msg.data, dtype=np.uint8)
    if data.size < 4 or data[0] != 0xFF or data[1] != 0xD8:
        raise ValueError("not a JPEG (no start-of-image marker)")
    img = cv2.imdecode(data, cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise ValueError("the JPEG does not decode")
    if img.size > max_pixels:
        raise ValueError(f"a {img.shape[1]}x{img.shape[0]} picture, more than {max_pixels} pixels")
    return img


def camera_info_msg(ns: int, frame_id: str, width: int, height: int, fx: float, fy: float, cx: float, cy: float):
    """sensor_msgs/CameraInfo of a rectified pinhole camera (no distortion)."""
    K = np.array([fx, 0.0, cx, 0.0, fy, cy, 0.0, 0.0, 1.0], dtype=np.float64)
    P = np.array([fx, 0.0, cx, 0.0, 0.0, fy, cy, 0.0, 0.0, 0.0, 1.0, 0.0], dtype=np.float64)
    R = np.array([1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0], dtype=np.float64)
    roi = T("sensor_msgs/msg/RegionOfInterest")(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    return T("sensor_msgs/msg/CameraInfo")(header=header(ns, frame_id), height=height, width=width,
                                           distortion_model="plumb_bob", d=np.zeros(5, np.float64), k=K, r=R, p=P,
                                           binning_x=0, binning_y=0, roi=roi)


def intrinsics_from_camera_info(msg) -> tuple[int, int, float, float, float, float]:
    """``(width, height, fx, fy, cx, cy)`` of a CameraInfo (of the rectified image: P, else K)."""
    p = [float(v) for v in msg.p]
    k = [float(v) for v in msg.k]
    fx, fy, cx, cy = (p[0], p[5], p[2], p[6]) if p[0] > 0 and p[5] > 0 else (k[0], k[4], k[2], k[5])
    w, h = int(msg.width), int(msg.height)
    if not (w > 0 and h > 0 and all(math.isfinite(v) for v in (fx, fy, cx, cy)) and fx > 0 and fy > 0):
        raise ValueError(f"camera info {w}x{h} fx={fx} fy={fy}: not a pinhole camera")
    return w, h, fx, fy, cx, cy


def hfov(width: int, fx: float) -> float:
    """The horizontal field of view (radians) of a focal length in pixels."""
    return 2.0 * math.atan((width / 2.0) / fx)


def focal(width: int, hfov_rad: float) -> float:
    return (width / 2.0) / math.tan(hfov_rad / 2.0)


# ------------------------------------------------------------------ the head
def joint_state_msg(ns: int, names: list[str], positions: list[float]):
    return T("sensor_msgs/msg/JointState")(header=header(ns, ""), name=list(names),
                                           position=np.asarray(positions, np.float64),
                                           velocity=np.zeros(0, np.float64), effort=np.zeros(0, np.float64))


def joints_from_state(msg, wanted: tuple[str, ...]) -> dict[str, float]:
    """The positions of the ``wanted`` joints a JointState names (finite ones only)."""
    out = {}
    pos = msg.position
    for i, n in enumerate(msg.name):
        if n in wanted and i < len(pos) and math.isfinite(float(pos[i])):
            out[n] = float(pos[i])
    return out


def head_command_msg(ros_type: str, ns: int, joints: tuple[str, str], pan: float, tilt: float, move_time_s: float = 0.0):
    """The pan/tilt command: a one-point JointTrajectory, or a Float64MultiArray [pan, tilt]."""
    if ros_type == "std_msgs/msg/Float64MultiArray":
        layout = T("std_msgs/msg/MultiArrayLayout")(dim=[], data_offset=0)
        return T("std_msgs/msg/Float64MultiArray")(layout=layout, data=np.array([pan, tilt], np.float64))
    sec = int(move_time_s)
    point = T("trajectory_msgs/msg/JointTrajectoryPoint")(
        positions=np.array([pan, tilt], np.float64), velocities=np.zeros(0, np.float64),
        accelerations=np.zeros(0, np.float64), effort=np.zeros(0, np.float64),
        time_from_start=T("builtin_interfaces/msg/Duration")(sec=sec, nanosec=int(round((move_time_s - sec) * 1e9))))
    return T("trajectory_msgs/msg/JointTrajectory")(header=header(ns, ""), joint_names=list(joints), points=[point])


def pan_tilt_from_command(msg, joints: tuple[str, str]) -> tuple[float, float] | None:
    """``(pan, tilt)`` a head command asks for (None when it names neither joint or has no point)."""
    if hasattr(msg, "joint_names"):
        if not msg.points:
            return None
        pos = msg.points[-1].positions
        got = {n: float(pos[i]) for i, n in enumerate(msg.joint_names) if i < len(pos)}
        if joints[0] not in got or joints[1] not in got:
            return None
        return got[joints[0]], got[joints[1]]
    data = msg.data
    if len(data) < 2:
        return None
    return float(data[0]), float(data[1])


# ------------------------------------------------------------------ bumpers
def hazard_vector_msg(ns: int, base_frame: str, frames: list[str]):
    """irobot_create_msgs/HazardDetectionVector with one BUMP per frame."""
    D = T("irobot_create_msgs/msg/HazardDetection")
    return T("irobot_create_msgs/msg/HazardDetectionVector")(
        header=header(ns, base_frame), detections=[D(header=header(ns, f), type=HAZARD_BUMP) for f in frames])


def bump_frames_from_hazards(msg) -> list[str]:
    """The frames of a HazardDetectionVector's BUMP detections (the other hazards are not bumps)."""
    return [str(d.header.frame_id) for d in msg.detections if int(d.type) == HAZARD_BUMP]


def bool_msg(value: bool):
    return T("std_msgs/msg/Bool")(data=bool(value))


def nearest_zone(x: float, y: float, zones: dict) -> str:
    """The zone (name -> object with x, y) nearest a contact point: how a simulated bumper picks its frame."""
    return min(zones, key=lambda z: (zones[z].x - x) ** 2 + (zones[z].y - y) ** 2)
