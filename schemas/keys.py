"""The one key-expression namespace of qnav.

Every key is ``qnav/<robot>/<service>/<topic>``: ``qnav/**`` taps every
message of every robot, ``qnav/r1/**`` one robot, ``qnav/*/vision/**`` the
Vision system of all robots.  Liveliness tokens live under
``qnav/<robot>/alive/<service>`` (a plain chunk: zenoh does not match
``@``-prefixed chunks with ``**``).

:data:`TOPICS` maps each ``<service>/<topic>`` (or ``*/<topic>`` for a topic
any service may publish, such as a bid) to the pydantic model it carries;
nothing else in the code base defines what travels on a key.

Sizes: every topic has a largest payload (``Topic.max_bytes``: JSON bytes,
or the pixels of a binary topic, whose JSON header travels as an attachment
of at most :data:`MAX_HEADER_BYTES`).  A subscriber drops a bigger sample
before parsing it, and a router refuses any message above
:data:`MAX_SAMPLE_BYTES` (see ``services/runtime/bus.py``).  The default,
:data:`MAX_JSON_BYTES`, is four times the largest message a full 30-landmark
map gives (about 18 KB of sightings); the topics above it carry longer lists.
"""
from __future__ import annotations

import re
from dataclasses import dataclass

from pydantic import BaseModel

from schemas import messages as m

ROOT = "qnav"

MAX_JSON_BYTES = 64 * 1024
MAX_HEADER_BYTES = 4096
MAX_SAMPLE_BYTES = m.MAX_FRAME_PIXELS + MAX_JSON_BYTES   # the largest sample of any topic, with its header
_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


def check_chunk(value: str, what: str) -> str:
    if not _CHUNK.match(value or ""):
        raise ValueError(f"{what} {value!r} must be letters, digits, '_' or '-'")
    return value


def key(robot: str, service: str, topic: str) -> str:
    return f"{ROOT}/{robot}/{service}/{topic}"


def query_key(robot: str, service: str, name: str) -> str:
    return f"{ROOT}/{robot}/{service}/query/{name}"


def alive_key(robot: str, service: str) -> str:
    return f"{ROOT}/{robot}/alive/{service}"


def robot_prefix(robot: str) -> str:
    return f"{ROOT}/{robot}/**"


@dataclass(frozen=True)
class Topic:
    """A topic: the publishing service (``*`` for any), the name and its model."""

    service: str
    name: str
    model: type[BaseModel]
    binary: bool = False  # payload is raw bytes, the model travels as the attachment
    doc: str = ""
    max_bytes: int = MAX_JSON_BYTES  # the largest payload (a binary topic's: its raw bytes)

    @property
    def path(self) -> str:
        return f"{self.service}/{self.name}"

    def key(self, robot: str, service: str | None = None) -> str:
        svc = self.service if self.service != "*" else (service or "*")
        return key(robot, svc, self.name)


_TOPICS = [
    # robot driver (simulator or real base)
    Topic("base", "odom", m.Odometry, doc="fuzzy wheel odometry since the previous message"),
    Topic("base", "bumper", m.BumperContact, doc="a bumper touched something"),
    Topic("base", "camera_state", m.CameraState, doc="pan and tilt of the camera head"),
    Topic("base", "frame", m.CameraFrameHeader, binary=True, doc="grayscale camera frame",
          max_bytes=m.MAX_FRAME_PIXELS),
    Topic("base", "labels", m.LabelDetections, doc="labels found in a frame by the camera itself (the fast sensor mode)"),
    Topic("referee", "trial", m.TrialEvent, doc="start and end of a simulated trial"),
    # executive systems
    Topic("pilot", "cmd_vel", m.MotionCommand, doc="velocity command to the robot base"),
    Topic("vision", "camera_cmd", m.CameraCommand, doc="pan and tilt command to the camera head"),
    Topic("vision", "sightings", m.Sightings, doc="landmarks recognised in the last frames"),
    Topic("visual_memory", "sightings", m.Sightings, doc="landmarks remembered, moved by odometry"),
    Topic("visual_memory", "obstacles", m.Obstacles, doc="bumped obstacles remembered",
          max_bytes=192 * 1024),  # 256 points of about 550 bytes
    # bidding
    Topic("*", "bid", m.Bid, doc="robot-level bid (Pilot, Navigation, teleop) to the Coordinator"),
    Topic("*", "nav_bid", m.Bid, doc="navigation agent bid to the Communicator"),
    Topic("coordinator", "decision", m.Decision, doc="robot-level arbitration result"),
    Topic("communicator", "decision", m.Decision, doc="navigation-level arbitration result"),
    # navigation agents
    Topic("target_tracker", "tracking", m.TargetStatus, doc="target location imprecision and at-target"),
    Topic("rescuer", "target", m.TargetAnnouncement, doc="the target to be reached"),
    Topic("map_manager", "locations", m.Sightings, doc="located landmarks, seen or computed"),
    Topic("map_manager", "snapshot", m.MapSnapshot, doc="topological map snapshot",
          max_bytes=256 * 1024),  # 4096 beta-units of at most 17 bytes, and the rest
    Topic("pilot", "blocked_edge", m.BlockedEdge, doc="a linear obstacle between two landmarks"),
    Topic("*", "map_request", m.MapRequest, doc="a question to the Map Manager"),
    Topic("map_manager", "reply", m.MapReply, doc="the Map Manager's answers"),
    # every service
    Topic("*", "status", m.ServiceStatus, doc="service health and counters"),
    Topic("*", "param", m.ParamRequest, doc="run-time parameter request"),
    Topic("*", "param_reply", m.ParamReply, doc="a service's answer to a parameter request",
          max_bytes=128 * 1024),  # a value and an error of 16384 characters, escaped
    # lockstep clock
    Topic("clock", "tick", m.Tick, doc="lockstep tick with the manifest of the previous tick"),
    Topic("*", "done", m.TickDone, doc="a participant finished a lockstep tick"),
]

TOPICS: dict[str, Topic] = {t.path: t for t in _TOPICS}


@dataclass(frozen=True)
class Query:
    """A question a service answers in real time as a Zenoh queryable, on
    ``qnav/<robot>/<service>/query/<name>``: the request's model (None: no
    payload) and the reply's."""

    service: str
    name: str
    request: type[BaseModel] | None
    reply: type[BaseModel]
    doc: str = ""

    def key(self, robot: str) -> str:
        return query_key(robot, self.service, self.name)


QUERIES: dict[str, Query] = {f"{q.service}/{q.name}": q for q in [
    Query("map_manager", "map_request", m.MapRequest, m.MapReply, "a diverting target or a quality, answered at once"),
    Query("map_manager", "snapshot", None, m.MapSnapshot, "the latest map snapshot (for agents that (re)start)"),
    Query("supervisor", "swap", m.SwapRequest, m.SwapReply, "replace a service's process (qnav up)"),
]}


def topic_for_key(k: str) -> Topic | None:
    """The topic a concrete key carries, or None if it is not ours."""
    parts = k.split("/")
    if len(parts) != 4 or parts[0] != ROOT:
        return None
    _, _robot, service, name = parts
    return TOPICS.get(f"{service}/{name}") or TOPICS.get(f"*/{name}")


def parse_key(k: str) -> tuple[str, str, str] | None:
    parts = k.split("/")
    if len(parts) != 4 or parts[0] != ROOT:
        return None
    return parts[1], parts[2], parts[3]


def keyexpr_matches(expr: str, k: str) -> bool:
    """Does the concrete key ``k`` match the key expression ``expr`` (``*``, ``**``)?"""
    return _match(expr.split("/"), k.split("/"))


def _match(e: list[str], k: list[str]) -> bool:
    if not e:
        return not k
    if e[0] == "**":
        return any(_match(e[1:], k[i:]) for i in range(len(k) + 1))
    if not k:
        return False
    if e[0] == "*" or e[0] == k[0]:
        return _match(e[1:], k[1:])
    return False
