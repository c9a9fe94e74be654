"""The ROS 2 contract: how qnav meets a ROS 2 robot on Zenoh, without ROS.

ROS 2's Zenoh middleware, rmw_zenoh (``rmw_zenoh_cpp``), puts every ROS 2
topic on a Zenoh key expression and announces every node, publisher and
subscription with a liveliness token.  This module writes and reads those
names, the attachment every sample carries, the QoS string of a token, the
ROS types qnav uses (CDR through ``rosbags``' typestores, never by hand) and
the robot preset: which topics, types, frames and limits a robot has.

What follows rmw_zenoh, and which version it follows (rmw_zenoh_cpp 0.2.5,
the Jazzy release line; ``docs/design.md`` and
``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``, ``qos.cpp`` of that line):

* data key: ``<domain id>/<topic without leading and trailing />/<DDS type
  name>/<type hash>``, e.g. ``0/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45...``
  (``TopicInfo``'s ``topic_keyexpr_``); the type hash is REP 2016's RIHS01
  of the type description, here ``rosbags``' ``Typestore.hash_rihs01``;
* liveliness tokens (``Entity::Entity``): ``@ros2_lv/<domain>/<session
  zid>/<node id>/<entity id>/<kind>/<enclave>/<namespace>/<node
  name>[/<topic>/<type>/<type hash>/<qos>]`` with kind ``NN`` (node: the
  entity id is the node id), ``MP`` (publisher) or ``MS`` (subscription),
  every name mangled (``/`` -> ``%``; an empty namespace or enclave is ``%``);
* the QoS chunk (``qos_to_keyexpr``): ``<reliability>:<durability>:<history>,<depth>:
  <deadline s>,<ns>:<lifespan s>,<ns>:<liveliness>,<lease s>,<ns>``, each
  number left empty when it is rmw_zenoh's default (reliable, volatile, keep
  last, depth 42, infinite durations, automatic liveliness);
* the entity GID: the XXH3-128 of the token's key expression, its low 64
  bits then its high 64 bits, little-endian (``Entity::Entity``);
* the sample attachment (design.md, Publishers): the sequence number
  (int64, little-endian), the source timestamp (int64 ns since the UNIX
  epoch, little-endian), one byte for the GID's length (16) and the GID.

The conversions between ROS messages and qnav's values are in one module,
:mod:`services.core.ros2_messages`; the transport that speaks this contract
is :mod:`services.runtime.rmw_zenoh`.
"""
from __future__ import annotations

import math
import re
import struct
from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

RMW_ZENOH_VERSION = "0.2.5"  # rmw_zenoh_cpp, Jazzy: the version every format here follows
ADMIN_SPACE = "@ros2_lv"
GID_SIZE = 16
ATTACHMENT_SIZE = 8 + 8 + 1 + GID_SIZE

# ROS types this contract uses; irobot_create_msgs is not in rosbags' typestores: its definitions are here
IROBOT_CREATE_MSGS = {
    "irobot_create_msgs/msg/HazardDetection": (
        "uint8 BACKUP_LIMIT=0\nuint8 BUMP=1\nuint8 CLIFF=2\nuint8 STALL=3\nuint8 WHEEL_DROP=4\n"
        "uint8 OBJECT_PROXIMITY=5\nstd_msgs/Header header\nuint8 type\n"),
    "irobot_create_msgs/msg/HazardDetectionVector": (
        "std_msgs/Header header\nirobot_create_msgs/HazardDetection[] detections\n"),
}
HAZARD_BUMP = 1

ROS_TYPES = (
    "nav_msgs/msg/Odometry", "sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage", "sensor_msgs/msg/CameraInfo",
    "sensor_msgs/msg/JointState", "std_msgs/msg/Bool", "irobot_create_msgs/msg/HazardDetectionVector",
    "geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped", "trajectory_msgs/msg/JointTrajectory",
    "std_msgs/msg/Float64MultiArray", "rosgraph_msgs/msg/Clock",
)


@lru_cache(maxsize=1)
def typestore():
    """rosbags' Jazzy typestore with irobot_create_msgs added (from the definitions above)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    add = {}
    for name, text in IROBOT_CREATE_MSGS.items():
        add.update(get_types_from_msg(text, name))
    ts.register(add)
    return ts


def dds_type_name(ros_type: str) -> str:
    """``nav_msgs/msg/Odometry`` -> ``nav_msgs::msg::dds_::Odometry_`` (the name DDS and rmw_zenoh use)."""
    pkg, kind, name = ros_type.split("/")
    return f"{pkg}::{kind}::dds_::{name}_"


def ros_type_name(dds: str) -> str:
    """The inverse of :func:`dds_type_name`."""
    m = re.fullmatch(r"([A-Za-z0-9_]+)::(msg|srv|action)::dds_::([A-Za-z0-9_]+)_", dds)
    if not m:
        raise ValueError(f"not a DDS type name: {dds!r}")
    return f"{m[1]}/{m[2]}/{m[3]}"


@lru_cache(maxsize=64)
def type_hash(ros_type: str) -> str:
    """REP 2016's RIHS01 hash of a ROS type, e.g. ``RIHS01_df668c74...`` for std_msgs/msg/String."""
    return typestore().hash_rihs01(ros_type)


def mangle(name: str) -> str:
    """A name as a liveliness token chunk: ``/`` -> ``%``; empty is ``%``."""
    return name.replace("/", "%") if name else "%"


def unmangle(chunk: str) -> str:
    return chunk.replace("%", "/")


def fq_topic(topic: str, namespace: str = "") -> str:
    """The fully qualified name of a topic: ``cmd_vel`` in ``/robot1`` is ``/robot1/cmd_vel``."""
    if topic.startswith("/"):
        return topic
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    return f"{ns}/{topic}"


def topic_key(domain: int, topic: str, ros_type: str) -> str:
    """The data key expression of a topic (fully qualified name)."""
    return f"{domain}/{topic.strip('/')}/{dds_type_name(ros_type)}/{type_hash(ros_type)}"


@dataclass(frozen=True)
class Qos:
    """A ROS 2 QoS profile, as far as a token carries it (rmw enum numbers)."""

    reliability: int = 1   # 1 reliable, 2 best effort
    durability: int = 2    # 1 transient local, 2 volatile
    history: int = 1       # 1 keep last, 2 keep all
    depth: int = 42

    def keyexpr(self) -> str:
        """rmw_zenoh's ``qos_to_keyexpr`` (durations and liveliness at their defaults)."""
        d = Qos()
        f = lambda v, dv: "" if v == dv else str(v)  # noqa: E731
        return (f"{f(self.reliability, d.reliability)}:{f(self.durability, d.durability)}:"
                f"{f(self.history, d.history)},{f(self.depth, d.depth)}:,:,:,,")


RELIABLE = Qos(depth=10)                          # rclcpp's default profile (depth 10)
SENSOR_DATA = Qos(reliability=2, depth=5)         # rclcpp's SensorDataQoS


def node_token(domain: int, zid: str, nid: int, name: str, namespace: str = "", enclave: str = "") -> str:
    return f"{ADMIN_SPACE}/{domain}/{zid}/{nid}/{nid}/NN/{mangle(enclave)}/{mangle(namespace)}/{mangle(name)}"


def entity_token(domain: int, zid: str, nid: int, eid: int, kind: Literal["MP", "MS"], node: str, topic: str,
                 ros_type: str, qos: Qos, namespace: str = "", enclave: str = "") -> str:
    return (f"{ADMIN_SPACE}/{domain}/{zid}/{nid}/{eid}/{kind}/{mangle(enclave)}/{mangle(namespace)}/{mangle(node)}/"
            f"{mangle(topic)}/{dds_type_name(ros_type)}/{type_hash(ros_type)}/{qos.keyexpr()}")


@dataclass(frozen=True)
class Entity:
    """What a liveliness token says."""

    domain: int
    zid: str
    kind: str
    node: str
    namespace: str
    topic: str | None = None
    ros_type: str | None = None
    type_hash: str | None = None
    qos: str | None = None


def parse_token(key: str) -> Entity | None:
    """A liveliness token's entity (None when the key is not one of rmw_zenoh's)."""
    parts = key.split("/")
    if len(parts) < 9 or parts[0] != ADMIN_SPACE or parts[5] not in ("NN", "MP", "MS", "SS", "SC"):
        return None
    try:
        domain = int(parts[1])
    except ValueError:
        return None
    ns = unmangle(parts[7])
    ns = "" if ns == "/" else ns
    e = dict(domain=domain, zid=parts[2], kind=parts[5], node=unmangle(parts[8]), namespace=ns)
    if parts[5] == "NN":
        return Entity(**e) if len(parts) == 9 else None
    if len(parts) != 13:
        return None
    try:
        rt = ros_type_name(parts[10])
    except ValueError:
        return None
    return Entity(**e, topic=unmangle(parts[9]), ros_type=rt, type_hash=parts[11], qos=parts[12])


def gid(token: str) -> bytes:
    """An entity's GID: the XXH3-128 of its token, low 64 bits then high 64 bits, little-endian."""
    import xxhash

    h = xxhash.xxh3_128_intdigest(token.encode())
    return (h & 0xFFFFFFFFFFFFFFFF).to_bytes(8, "little") + (h >> 64).to_bytes(8, "little")


def attachment(seq: int, timestamp_ns: int, gid_: bytes) -> bytes:
    if len(gid_) != GID_SIZE:
        raise ValueError(f"a GID has {GID_SIZE} bytes, not {len(gid_)}")
    return struct.pack("<qqB", seq, timestamp_ns, GID_SIZE) + gid_


def parse_attachment(data: bytes | None) -> tuple[int, int, bytes] | None:
    """``(seq, source timestamp ns, gid)``, or None for a missing or malformed attachment."""
    if data is None or len(data) != ATTACHMENT_SIZE or data[16] != GID_SIZE:
        return None
    seq, ts, _ = struct.unpack_from("<qqB", data)
    return seq, ts, bytes(data[17:])


# ------------------------------------------------------------------ the robot preset
_TOPIC = re.compile(r"^/?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$")
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")


def _topic(v: str) -> str:
    if not _TOPIC.match(v):
        raise ValueError(f"{v!r} is not a ROS 2 topic name (letters, digits, _ and /, no // or trailing /)")
    return v


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class BumperZone(_M):
    """Where a bumper (or a hazard frame) touches, in the base frame (REP 103: x forward, y left)."""

    side: Literal["front", "rear"]
    x: float = Field(ge=-2.0, le=2.0)
    y: float = Field(ge=-2.0, le=2.0)


class Bumpers(_M):
    type: Literal["irobot_create_msgs/msg/HazardDetectionVector", "std_msgs/msg/Bool"] = Field(
        description="a Create 3's hazard vector (bumps named by frame) or one Bool topic per bumper")
    topic: str | None = Field(default=None, description="the HazardDetectionVector topic")
    zones: dict[str, BumperZone] = Field(
        description="HazardDetectionVector: frame_id -> contact point; Bool: topic -> contact point")

    @model_validator(mode="after")
    def _check(self) -> "Bumpers":
        if not self.zones:
            raise ValueError("bumpers need at least one zone")
        if self.type.endswith("HazardDetectionVector"):
            if self.topic is None:
                raise ValueError("a HazardDetectionVector bumper needs its topic")
            _topic(self.topic)
        else:
            if self.topic is not None:
                raise ValueError("Bool bumpers are one topic each: name them as the zones, not in topic")
            for t in self.zones:
                _topic(t)
        return self


class Odom(_M):
    topic: str = "odom"
    spreads: Literal["covariance", "model"] = Field(
        default="model", description="the fuzzy odometry's spreads: from the message's twist covariance "
                                     "(k_sigma standard deviations) or from the noise model below")
    k_sigma: float = Field(default=3.5, gt=0, le=10, description="spreads are this many standard deviations")
    # the noise model: sd = floor + per_metre * distance + per_radian * |turn|, per axis
    sd_floor: float = Field(default=1e-3, ge=0, le=1)
    sd_per_metre: float = Field(default=0.03, ge=0, le=1, description="x/y sd per metre travelled")
    sd_per_radian: float = Field(default=0.015, ge=0, le=1, description="x/y sd per radian turned")
    yaw_sd_per_radian: float = Field(default=0.06, ge=0, le=1)
    yaw_sd_per_metre: float = Field(default=0.015, ge=0, le=1)
    max_gap_s: float = Field(default=1.0, gt=0, le=10,
                             description="odometry messages further apart start a new reference (no jump)")


class Camera(_M):
    topic: str = "camera/image_raw"
    type: Literal["sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"] = "sensor_msgs/msg/Image"
    info_topic: str | None = Field(default="camera/camera_info", description="its CameraInfo (None: hfov_deg)")
    hfov_deg: float = Field(default=45.0, gt=1, lt=179, description="the field of view until a CameraInfo comes")
    frame_id: str = "camera_link"
    max_rate_hz: float = Field(default=10.0, gt=0, le=60, description="frames passed on to qnav at most this often")
    lockstep_rate_hz: float = Field(
        default=10.0, gt=0, le=100, description="lockstep only (a simulated robot on ROS sim time): it takes a frame "
                                                "every 1/this simulated seconds and the bridge waits for it then")


class Head(_M):
    """A pan/tilt unit; ``None`` in the preset for a fixed camera."""

    joint_states: str = "joint_states"
    pan_joint: str = "pan_joint"
    tilt_joint: str = "tilt_joint"
    command_topic: str = "head_controller/joint_trajectory"
    command_type: Literal["trajectory_msgs/msg/JointTrajectory", "std_msgs/msg/Float64MultiArray"] = \
        "trajectory_msgs/msg/JointTrajectory"
    pan_limit_deg: float = Field(default=100.0, gt=0, le=180)
    tilt_limit_deg: float = Field(default=25.0, gt=0, le=90)
    move_time_s: float = Field(default=0.0, ge=0, le=10,
                               description="JointTrajectory: time_from_start of the point (0: as fast as it can)")

    @field_validator("pan_joint", "tilt_joint")
    @classmethod
    def _joint(cls, v: str) -> str:
        if not v or len(v) > 128:
            raise ValueError("a joint name is 1 to 128 characters")
        return v


class CmdVel(_M):
    topic: str = "cmd_vel"
    type: Literal["geometry_msgs/msg/Twist", "geometry_msgs/msg/TwistStamped"] = "geometry_msgs/msg/Twist"
    max_v: float = Field(default=0.3, gt=0, le=2, description="m/s, forward and back")
    max_w: float = Field(default=1.0, gt=0, le=2 * math.pi, description="rad/s")
    deadman_s: float = Field(default=0.3, gt=0, le=5, description="no motion decision for this long: zero")


class RobotPreset(_M):
    """A ROS 2 robot as qnav sees it: one file (``deploy/ros2/*.yaml``)."""

    name: str = Field(description="what the robot is, for people")
    domain_id: int = Field(default=0, ge=0, le=232, description="ROS_DOMAIN_ID")
    namespace: str = Field(default="", description="the robot's ROS namespace ('' or /name)")
    node_name: str = Field(default="qnav_bridge", description="the bridge's ROS node name")
    base_frame: str = Field(default="base_link", description="REP 105")
    odom_frame: str = Field(default="odom", description="REP 105")
    odom: Odom = Odom()
    camera: Camera = Camera()
    head: Head | None = Head()
    bumpers: Bumpers
    cmd_vel: CmdVel = CmdVel()
    clock_topic: str = Field(default="/clock", description="ROS sim time (lockstep)")
    sensor_qos_best_effort: bool = Field(default=True, description="subscribe to the camera as SensorDataQoS does")

    @field_validator("namespace")
    @classmethod
    def _ns(cls, v: str) -> str:
        if v and not _TOPIC.match(v):
            raise ValueError(f"{v!r} is not a ROS 2 namespace")
        return "/" + v.strip("/") if v else ""

    @field_validator("node_name", "base_frame", "odom_frame")
    @classmethod
    def _name(cls, v: str) -> str:
        if not _NAME.match(v):
            raise ValueError(f"{v!r}: letters, digits and _, starting with a letter")
        return v

    @model_validator(mode="after")
    def _topics(self) -> "RobotPreset":
        for t in self.topics().values():
            _topic(t)
        return self

    def topics(self) -> dict[str, str]:
        """Every topic the preset names, by role (relative names as written)."""
        out = {"odom": self.odom.topic, "camera": self.camera.topic, "cmd_vel": self.cmd_vel.topic,
               "clock": self.clock_topic}
        if self.camera.info_topic:
            out["camera_info"] = self.camera.info_topic
        if self.head is not None:
            out["joint_states"] = self.head.joint_states
            out["head_cmd"] = self.head.command_topic
        if self.bumpers.topic:
            out["bumpers"] = self.bumpers.topic
        else:
            for t in self.bumpers.zones:
                out[f"bumper:{t}"] = t
        return out

    def fq(self, topic: str) -> str:
        return fq_topic(topic, self.namespace)
