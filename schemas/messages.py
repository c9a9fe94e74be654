"""Every message that travels on the qnav bus (the wire contract).

All messages are pydantic v2 models encoded as JSON, except camera frames,
whose pixels travel as the raw payload with a :class:`CameraFrameHeader` as
the zenoh attachment.  Every message carries a header: ``stamp`` (seconds on
the clock the run uses: simulator time in lockstep, wall time on a robot),
``sender`` (the publishing service instance) and ``seq`` (per sender and key).

Units: metres, seconds, radians.  Egocentric frame: x forward, y left,
angles counter-clockwise with 0 straight ahead.  Pan positive is left.
NaN and infinity are refused everywhere.

Limits.  Every list, mapping and string has a maximum length, chosen from
what the system can produce (so that one valid message can never block a
service), and :mod:`schemas.keys` gives every topic a maximum payload size,
checked before a payload is parsed:

* a landmark code is one of the printed ones (``label.MIN_CODE`` to
  ``label.MAX_CODE``, 1 to 30), and a list of sightings (a viewframe) holds
  each code at most once, so at most :data:`MAX_LANDMARKS` (30) sightings;
* a map over those 30 landmarks: at most 2n-5 = 55 regions and 3n-6 = 84 arcs
  (a planar triangulation), n(n-1)/2 = 435 blocked edges, 30 located
  landmarks; beta-units accumulate over the map's edge flips, so their bound
  (:data:`MAX_BETA_UNITS`) is far above the 42 of a whole class-4 trial;
* remembered obstacle points: :data:`MAX_OBSTACLE_POINTS` (the Visual
  Memory's ``max_obstacles`` is 200);
* a camera frame of at most :data:`MAX_FRAME_PIXELS` pixels (1920 x 1080 fits;
  the simulated camera's 640 x 480 is 307,200);
* a lockstep manifest of at most :data:`MAX_MANIFEST_KEYS` keys, each with at
  most :data:`MAX_PER_TICK` messages (a whole trial publishes at most 2 a key
  a tick, and 28 keys);
* free text (a reason, an error, a parameter's string value) of
  :data:`MAX_TEXT` characters, :data:`MAX_PARAM_TEXT` for a parameter value
  (``qnav param get SERVICE '*'`` returns every parameter as one JSON string).
"""
from __future__ import annotations

import math
from typing import Annotated, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, model_validator

from schemas import label
from schemas.fuzzy import FuzzyMsg

PI = math.pi
Angle = Annotated[float, Field(ge=-2 * PI, le=2 * PI)]
Name = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_\-]+$")]

# ------------------------------------------------------------------ limits
MAX_LANDMARKS = label.MAX_CODE - label.MIN_CODE + 1   # 30: the codes there are
MAX_REGIONS = 2 * MAX_LANDMARKS - 5                   # 55: triangles of a triangulation of 30 points
MAX_ARCS = 3 * MAX_LANDMARKS - 6                      # 84: its edges (an upper bound on its adjacent pairs)
MAX_EDGES = MAX_LANDMARKS * (MAX_LANDMARKS - 1) // 2  # 435: every pair of landmarks
MAX_BETA_UNITS = 4096
MAX_OBSTACLE_POINTS = 256
MAX_AVOID = 64
MAX_FRAME_SIDE = 4096
MAX_FRAME_PIXELS = 1920 * 1080
MAX_PER_TICK = 16        # messages a participant may publish on one key in one lockstep tick
MAX_MANIFEST_KEYS = 256    # keys in a manifest (a trial has 28)
MAX_KEY = 160            # characters of a key: qnav/<robot>/<service>/<topic>, names of at most 64
MAX_REASONS = 64         # entries of a status's rejects_by_reason and counters
MAX_TEXT = 2048
MAX_PARAM_TEXT = 16384

Code = Annotated[int, Field(ge=label.MIN_CODE, le=label.MAX_CODE)]
Text = Annotated[str, Field(max_length=MAX_TEXT)]
KeyText = Annotated[str, Field(min_length=1, max_length=MAX_KEY)]
PerTick = Annotated[int, Field(ge=0, le=MAX_PER_TICK)]


class Msg(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, defer_build=True)

    stamp: float = Field(ge=0.0, description="seconds on the run's clock")
    sender: Name = Field(description="publishing service instance")
    seq: int = Field(default=0, ge=0, description="sequence number per sender and key")


# --------------------------------------------------------------- robot base
class Odometry(Msg):
    """Fuzzy wheel odometry: the motion since the previous message, in the
    previous body frame (paper 4.2.1: imprecision higher when turning)."""

    dx: FuzzyMsg
    dy: FuzzyMsg
    dyaw: FuzzyMsg
    dt: float = Field(ge=0.0, le=10.0)


class BumperContact(Msg):
    side: Literal["front", "rear"]
    x: float = Field(ge=-2.0, le=2.0, description="contact point, egocentric")
    y: float = Field(ge=-2.0, le=2.0)


class CameraState(Msg):
    pan: Annotated[float, Field(ge=-PI, le=PI)]
    tilt: Annotated[float, Field(ge=-PI / 2, le=PI / 2)]


class CameraFrameHeader(Msg):
    """Header of a camera frame; the payload is ``height*width`` bytes, mono8.

    The pixels are rectified (a real camera's driver undistorts them with its
    calibration before publishing) and follow the pinhole model of
    :class:`schemas.label.CameraIntrinsics`.  Without ``fx`` (the simulated
    camera) the focal length follows from ``hfov``, pixels are square and the
    principal point is the image centre; a real camera's driver (``qnav
    camera``, calibrated or not) gives all of ``fx``, ``fy``, ``cx``, ``cy``
    (pixels; ``hfov`` then is 2 atan(width / 2 fx)), which also tells Vision
    the frame is a real camera's."""

    width: int = Field(gt=0, le=MAX_FRAME_SIDE)
    height: int = Field(gt=0, le=MAX_FRAME_SIDE)
    encoding: Literal["mono8"] = "mono8"
    pan: Annotated[float, Field(ge=-PI, le=PI)] = Field(description="pan when the frame was taken")
    tilt: Annotated[float, Field(ge=-PI / 2, le=PI / 2)]
    hfov: float = Field(gt=0.0, lt=PI, description="horizontal field of view")
    fx: float | None = Field(default=None, gt=0.0, le=100.0 * MAX_FRAME_SIDE,
                             description="horizontal focal length, pixels (None: from hfov)")
    fy: float | None = Field(default=None, gt=0.0, le=100.0 * MAX_FRAME_SIDE,
                             description="vertical focal length, pixels (None: fx)")
    cx: float | None = Field(default=None, ge=-MAX_FRAME_SIDE, le=2 * MAX_FRAME_SIDE,
                             description="principal point column, pixels (None: (width - 1) / 2)")
    cy: float | None = Field(default=None, ge=-MAX_FRAME_SIDE, le=2 * MAX_FRAME_SIDE,
                             description="principal point row, pixels (None: (height - 1) / 2)")

    @model_validator(mode="after")
    def _frame_size(self) -> "CameraFrameHeader":
        if self.width * self.height > MAX_FRAME_PIXELS:
            raise ValueError(f"a frame has at most {MAX_FRAME_PIXELS} pixels, not {self.width}x{self.height}")
        given = [v is not None for v in (self.fx, self.fy, self.cx, self.cy)]
        if any(given) and not all(given):
            raise ValueError("a frame's intrinsics are all of fx, fy, cx, cy or none of them")
        return self

    def intrinsics(self) -> label.CameraIntrinsics:
        """The pinhole model of this frame."""
        if self.fx is None:
            return label.CameraIntrinsics(self.width, self.height, math.degrees(self.hfov))
        return label.CameraIntrinsics.from_matrix(self.width, self.height, self.fx, self.fy, self.cx, self.cy)


class LabelDetection(BaseModel):
    """One label a camera found in one frame, in pixels of its rectified
    image (u right, v down): what Vision's detector measures of a label."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, defer_build=True)

    code: Code
    u: float = Field(ge=-MAX_FRAME_SIDE, le=2 * MAX_FRAME_SIDE, description="the sheet's centre, column")
    v: float = Field(ge=-MAX_FRAME_SIDE, le=2 * MAX_FRAME_SIDE, description="the sheet's centre, row")
    top_v: float = Field(ge=-MAX_FRAME_SIDE, le=2 * MAX_FRAME_SIDE, description="the bars' top row at column u")
    bottom_v: float = Field(ge=-MAX_FRAME_SIDE, le=2 * MAX_FRAME_SIDE, description="the bars' bottom row at column u")
    bar_height_px: float = Field(gt=0.0, le=2 * MAX_FRAME_SIDE)
    bar_width_px: float = Field(gt=0.0, le=MAX_FRAME_SIDE, description="one bar's width along the rows")
    cos_view: float = Field(ge=0.0, le=1.0, description="cos of the angle between the label's normal and the view")
    skew: float = Field(ge=-10.0, le=10.0, description="(last bar's height - first's) / height: > 0, left side farther")
    contrast: float = Field(default=0.0, ge=0.0, le=255.0, description="paper minus ink, grey levels")
    bars_u: tuple[float, float] = Field(description="the first bar's left edge and the last bar's right edge, columns")


class LabelDetections(Msg):
    """The labels found in one frame by a camera that finds them itself: a
    smart camera, or the simulator's fast sensor mode (``--camera model``).
    The frame's geometry is :class:`CameraFrameHeader`'s, without pixels."""

    width: int = Field(gt=0, le=MAX_FRAME_SIDE)
    height: int = Field(gt=0, le=MAX_FRAME_SIDE)
    pan: Annotated[float, Field(ge=-PI, le=PI)] = Field(description="pan when the frame was taken")
    tilt: Annotated[float, Field(ge=-PI / 2, le=PI / 2)]
    hfov: float = Field(gt=0.0, lt=PI, description="horizontal field of view")
    detections: tuple[LabelDetection, ...] = Field(default=(), max_length=4 * MAX_LANDMARKS,
                                                   description="every label side found (a box shows up to two)")

    def intrinsics(self) -> label.CameraIntrinsics:
        return label.CameraIntrinsics(self.width, self.height, math.degrees(self.hfov))


class TrialEvent(Msg):
    event: Literal["start", "end"]
    scenario: str = Field(max_length=128)
    start: int = Field(ge=0)
    seed: int
    reached: bool | None = None
    failure: str | None = Field(default=None, max_length=64)


# --------------------------------------------------------- executive commands
class MotionCommand(Msg):
    v: float = Field(ge=-2.0, le=2.0, description="forward speed, m/s")
    w: float = Field(ge=-2 * PI, le=2 * PI, description="turn rate, rad/s")


class CameraCommand(Msg):
    pan: Annotated[float, Field(ge=-PI, le=PI)]
    tilt: Annotated[float, Field(ge=-PI / 2, le=PI / 2)]


# ---------------------------------------------------------------- perception
class LandmarkSighting(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, defer_build=True)

    code: Code
    distance: FuzzyMsg
    heading: FuzzyMsg
    source: Literal["vision", "memory", "map"] = "vision"
    imprecision: float = Field(default=0.0, ge=0.0, le=1.0, description="paper eq. (3)")
    elevation: float | None = Field(default=None, ge=-PI / 2, le=PI / 2,
                                    description="elevation of the label's centre above the camera's horizon")


class Sightings(Msg):
    """Landmarks at fuzzy egocentric polar locations (distance, heading)."""

    sightings: tuple[LandmarkSighting, ...] = Field(default=(), max_length=MAX_LANDMARKS,
                                                    description="each landmark code at most once")
    pan: float | None = Field(default=None, ge=-PI, le=PI, description="camera pan of the view, if a view")
    tilt: float | None = Field(default=None, ge=-PI / 2, le=PI / 2)

    @model_validator(mode="after")
    def _one_per_code(self) -> "Sightings":
        codes = [s.code for s in self.sightings]
        if len(set(codes)) != len(codes):
            raise ValueError("a landmark code appears more than once")
        return self


class ObstaclePoint(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, defer_build=True)

    x: FuzzyMsg
    y: FuzzyMsg
    normal: Annotated[float, Field(ge=-PI, le=PI)] | None = Field(
        default=None, description="egocentric heading from the robot to the point when it bumped there, now: the "
                                  "obstacle lies beyond the point that way (None: unknown)")


class Obstacles(Msg):
    points: tuple[ObstaclePoint, ...] = Field(default=(), max_length=MAX_OBSTACLE_POINTS)


# ------------------------------------------------------------------- bidding
class Move(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, defer_build=True)
    kind: Literal["move"] = "move"
    direction: Annotated[float, Field(ge=-PI, le=PI)] = Field(description="egocentric heading to move in")
    speed: float = Field(default=1.0, ge=0.0, le=1.0, description="fraction of the Pilot's top speed")


class Stop(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", defer_build=True)
    kind: Literal["stop"] = "stop"


class Look(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, defer_build=True)
    kind: Literal["look"] = "look"
    pan: Annotated[float, Field(ge=-PI, le=PI)]
    tilt: Annotated[float, Field(ge=-PI / 2, le=PI / 2)] = 0.0


Action = Annotated[Union[Move, Stop, Look], Field(discriminator="kind")]
Resource = Literal["motion", "camera"]


class Bid(Msg):
    """A bid for a resource (paper section 4): urgency in [0, 1]."""

    bidder: Name
    resource: Resource
    action: Action
    value: float = Field(ge=0.0, le=1.0)
    ttl: float = Field(default=0.5, gt=0.0, le=10.0, description="seconds the bid stays valid")
    origin: Name | None = Field(default=None, description="agent whose bid a forwarder passes on")

    @model_validator(mode="after")
    def _action_fits_resource(self) -> "Bid":
        if self.resource == "motion" and self.action.kind == "look":
            raise ValueError("a motion bid cannot carry a look action")
        if self.resource == "camera" and self.action.kind != "look":
            raise ValueError(f"a camera bid must carry a look action, not {self.action.kind}")
        return self


class Decision(Msg):
    """The result of one arbitration round for one resource."""

    resource: Resource
    winner: Name | None = None
    origin: Name | None = None
    action: Action | None = None
    value: float | None = Field(default=None, ge=0.0, le=1.0)
    ttl: float = Field(default=0.5, gt=0.0, le=10.0)
    candidates: int = Field(default=0, ge=0)


# ------------------------------------------------------------ navigation
class EdgeTarget(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", defer_build=True)
    kind: Literal["edge"] = "edge"
    left: int = Field(ge=0)
    right: int = Field(ge=0)


class LandmarkTarget(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid", defer_build=True)
    kind: Literal["landmark"] = "landmark"
    code: int = Field(ge=0)


TargetSpec = Annotated[Union[LandmarkTarget, EdgeTarget], Field(discriminator="kind")]


class TargetAnnouncement(Msg):
    target: TargetSpec
    goal: int = Field(ge=0, description="the original target landmark")
    diverting: int = Field(default=0, ge=0, description="diverting targets computed so far")


class TargetStatus(Msg):
    target: TargetSpec | None = None
    imprecision: float = Field(ge=0.0, le=1.0, description="paper eq. (6)")
    heading: float | None = Field(default=None, ge=-PI, le=PI)
    distance: FuzzyMsg | None = None
    at_target: bool = False
    tilt: float | None = Field(default=None, ge=-PI / 2, le=PI / 2,
                               description="the camera tilt to look at the target's label from here (its elevation as "
                               "last seen, or its measured height over the camera at the estimated distance)")


class Arc(BaseModel):
    """An arc of the topological map: regions a and b share ``edge``."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, defer_build=True)
    a: tuple[Code, Code, Code]
    b: tuple[Code, Code, Code]
    edge: tuple[Code, Code]
    cost: float | None = Field(description="None is an infinite cost (blocked)")


class MapSnapshot(Msg):
    """The Map Manager's map: regions (landmark triples), arcs with costs,
    beta-units (A, B, C, D: ABC/D), blocked edges, located landmarks."""

    regions: tuple[tuple[Code, Code, Code], ...] = Field(default=(), max_length=MAX_REGIONS)
    arcs: tuple[Arc, ...] = Field(default=(), max_length=MAX_ARCS)
    beta_units: tuple[tuple[Code, Code, Code, Code], ...] = Field(default=(), max_length=MAX_BETA_UNITS)
    blocked: tuple[tuple[Code, Code], ...] = Field(default=(), max_length=MAX_EDGES)
    located: tuple[Code, ...] = Field(default=(), max_length=MAX_LANDMARKS)
    refused: int = Field(default=0, ge=0, description="configurations refused so far (singular fuzzy matrix)")


class BlockedEdge(Msg):
    """A linear obstacle found along the line between landmarks a and b."""

    a: Code
    b: Code


class MapRequest(Msg):
    """A question to the Map Manager (answered on ``map_manager/reply``)."""

    request_id: int = Field(ge=0)
    kind: Literal["diverting_target", "quality"]
    target: int | None = Field(default=None, ge=0, description="for a diverting target: the landmark to reach")
    codes: tuple[Code, ...] = Field(default=(), max_length=MAX_LANDMARKS,
                                    description="for a quality: the landmarks of the set")
    avoid: tuple[tuple[Code, Code], ...] = Field(default=(), max_length=MAX_AVOID,
                                               description="for a diverting target: edges the robot failed to cross "
                                               "lately, not to be used for this answer")
    toward: float | None = Field(default=None, ge=-PI, le=PI,
                                 description="for a diverting target: an egocentric heading along which the robot "
                                 "failed to make progress; the edge of its region that way is not used")
    skip: tuple[Code, ...] = Field(default=(), max_length=MAX_LANDMARKS,
                                   description="for a diverting target: landmarks not to propose when the target is "
                                   "in no region (reached lately without locating the target there)")
    crossed: tuple[Code, Code] | None = Field(default=None, description="for a diverting target: the edge (left, "
                                              "right) the robot has just crossed, leaving left on its left: near it, "
                                              "the robot is in the region beyond it")
    shortcut: bool = Field(default=False, description="for a diverting target: the target itself when it is located "
                           "and the straight way to it crosses no blocked edge (asked once a diverting target is "
                           "reached)")
    blocked: bool = Field(default=False, description="for a diverting target: asked because the way ahead is "
                          "blocked (the Pilot reported a wall, or kept avoiding)")


class DivertingTarget(BaseModel):
    """Paper 3.4: an edge to cross (leave ``left`` on the left), a direction
    (the edge has a virtual landmark), a landmark to approach, or none."""

    model_config = ConfigDict(frozen=True, extra="forbid", allow_inf_nan=False, defer_build=True)
    kind: Literal["edge", "direction", "landmark", "none"]
    left: int | None = Field(default=None, ge=0)
    right: int | None = Field(default=None, ge=0)
    heading: float | None = Field(default=None, ge=-PI, le=PI)
    code: int | None = Field(default=None, ge=0)
    reason: Text = ""
    avoided: tuple[tuple[Code, Code], ...] = Field(default=(), max_length=MAX_AVOID + 1, description="edges treated as blocked for this answer "
                                                 "(the request's avoid, and its toward's edge)")


class MapReply(Msg):
    request_id: int = Field(ge=0)
    requester: Name
    kind: Literal["diverting_target", "quality"]
    quality: float | None = Field(default=None, ge=0.0, le=1.0)
    diverting: DivertingTarget | None = None


class ParamReply(Msg):
    request_seq: int = Field(ge=0)
    requester: Name
    name: str = Field(max_length=MAX_KEY)
    value: float | int | bool | Annotated[str, Field(max_length=MAX_PARAM_TEXT)] | None = None
    ok: bool
    error: str | None = Field(default=None, max_length=MAX_PARAM_TEXT)


# ---------------------------------------------------------------- operations
LIFECYCLE = ("starting", "active", "draining", "stopped")


class ServiceStatus(Msg):
    """A service's health, counters and lifecycle state, every ``status_period_s``
    and at each lifecycle transition (on the real-time clock)."""

    service: Name
    state: Literal["starting", "running", "stopping"]
    lifecycle: Literal["starting", "active", "draining", "stopped"] | None = Field(
        default=None,
        description="the lifecycle state, as a ROS 2 managed node's: starting (subscribed and declared, not yet "
                    "serving), active (serving), draining (deactivating: a motion owner has sent its stop), stopped "
                    "(its last status; its liveliness goes next). state says the same in fewer words (active: "
                    "running; draining and stopped: stopping). Absent from senders older than this field")
    pid: int = Field(ge=0)
    clock: Literal["lockstep", "realtime"]
    msgs_in: int = Field(ge=0)
    msgs_out: int = Field(ge=0)
    rejects: int = Field(ge=0)
    rejects_by_reason: dict[Name, Annotated[int, Field(ge=0)]] = Field(
        default_factory=dict, max_length=MAX_REASONS,
        description="messages dropped, by reason: a validation error's type, or queue_full, rate_limited, too_large")
    bids: int = Field(default=0, ge=0)
    counters: dict[Name, int] = Field(default_factory=dict, max_length=MAX_REASONS,
                                      description="the service's own counters (bids, answered, ...)")
    uptime_s: float = Field(ge=0.0)


class ParamRequest(Msg):
    """Get or set a parameter of a running service (``name`` "*" gets them all)."""

    op: Literal["get", "set"]
    service: Name
    name: str = Field(min_length=1, max_length=64)
    value: float | int | bool | Annotated[str, Field(max_length=MAX_PARAM_TEXT)] | None = None


class SwapRequest(Msg):
    """Ask a supervisor (``qnav up``) to replace a service's process: the new
    one is started, and the old one stopped once the new one reports."""

    service: Name


class SwapReply(Msg):
    service: Name
    ok: bool
    old_pid: int | None = Field(default=None, ge=0)
    new_pid: int | None = Field(default=None, ge=0)
    error: str | None = Field(default=None, max_length=MAX_TEXT)


# ---------------------------------------------------------------- lockstep
class Tick(Msg):
    """Lockstep tick t: consume the messages stamped t-1 listed in ``manifest``."""

    tick: int = Field(ge=0)
    dt: float = Field(gt=0.0, le=1.0)
    manifest: dict[KeyText, PerTick] = Field(default_factory=dict, max_length=MAX_MANIFEST_KEYS,
                                             description="key -> messages published at tick-1")
    stop: bool = False


class TickDone(Msg):
    tick: int = Field(ge=0)
    published: dict[KeyText, PerTick] = Field(default_factory=dict, max_length=MAX_MANIFEST_KEYS,
                                              description="key -> messages published this tick")


MODELS: tuple[type[Msg], ...] = (
    Odometry, BumperContact, CameraState, CameraFrameHeader, LabelDetections, TrialEvent, MotionCommand, CameraCommand,
    Sightings, Obstacles, Bid, Decision, TargetAnnouncement, TargetStatus, MapSnapshot, BlockedEdge,
    MapRequest, MapReply, ServiceStatus, ParamRequest, ParamReply, SwapRequest, SwapReply, Tick, TickDone,
)
