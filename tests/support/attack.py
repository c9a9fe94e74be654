"""What the attacking tests share (issue 14): a valid message of every model,
the largest valid message of every bounded topic, Hypothesis strategies for
hostile payloads and keys, and a service that subscribes to every topic."""
from __future__ import annotations

import json
import math

from hypothesis import strategies as st

from schemas import keys
from schemas import messages as m
from schemas.fuzzy import ALPHA_LEVELS, FuzzyMsg
from services.runtime.service import Service

F = FuzzyMsg(lo=tuple(1.0 - 0.5 * (1 - a) for a in ALPHA_LEVELS), hi=tuple(1.0 + 0.5 * (1 - a) for a in ALPHA_LEVELS))
_H = dict(stamp=1.0, seq=3)


def _sighting(code: int) -> m.LandmarkSighting:
    return m.LandmarkSighting(code=code, distance=F, heading=F, source="vision", imprecision=0.2, elevation=0.1)


def _label(code: int, x: float = 3.0) -> m.LabelDetection:
    return m.LabelDetection(code=code, u=x, v=x, top_v=x - 1, bottom_v=x + 1, bar_height_px=2.0, bar_width_px=0.25,
                            cos_view=0.9, skew=0.01, contrast=40.0, bars_u=(x - 1, x + 1))


def example(model: type[m.Msg], sender: str) -> m.Msg:
    """A valid message of ``model`` sent by ``sender``."""
    h = dict(_H, sender=sender)
    return {
        m.Odometry: lambda: m.Odometry(**h, dx=F, dy=F, dyaw=F, dt=0.05),
        m.BumperContact: lambda: m.BumperContact(**h, side="front", x=0.3, y=0.0),
        m.CameraState: lambda: m.CameraState(**h, pan=0.1, tilt=0.0),
        m.CameraFrameHeader: lambda: m.CameraFrameHeader(**h, width=8, height=6, pan=0.0, tilt=0.0, hfov=0.8),
        m.LabelDetections: lambda: m.LabelDetections(**h, width=8, height=6, pan=0.0, tilt=0.0, hfov=0.8,
                                                     detections=(_label(4),)),
        m.TrialEvent: lambda: m.TrialEvent(**h, event="start", scenario="x", start=0, seed=0),
        m.MotionCommand: lambda: m.MotionCommand(**h, v=0.2, w=0.1),
        m.CameraCommand: lambda: m.CameraCommand(**h, pan=0.2, tilt=0.1),
        m.Sightings: lambda: m.Sightings(**h, sightings=(_sighting(3), _sighting(7)), pan=0.0, tilt=0.0),
        m.Obstacles: lambda: m.Obstacles(**h, points=(m.ObstaclePoint(x=F, y=F),)),
        m.Bid: lambda: m.Bid(**h, bidder=sender, resource="motion", action=m.Move(direction=0.1), value=0.5),
        m.Decision: lambda: m.Decision(**h, resource="motion", winner="pilot", action=m.Stop(), value=0.5),
        m.TargetAnnouncement: lambda: m.TargetAnnouncement(**h, target=m.LandmarkTarget(code=5), goal=5),
        m.TargetStatus: lambda: m.TargetStatus(**h, imprecision=0.3, heading=0.1, distance=F),
        m.MapSnapshot: lambda: m.MapSnapshot(**h, regions=((1, 2, 3),), located=(1, 2, 3)),
        m.BlockedEdge: lambda: m.BlockedEdge(**h, a=1, b=2),
        m.MapRequest: lambda: m.MapRequest(**h, request_id=1, kind="quality", codes=(1, 2, 3)),
        m.MapReply: lambda: m.MapReply(**h, request_id=1, requester="rescuer", kind="quality", quality=0.5),
        m.ServiceStatus: lambda: m.ServiceStatus(**h, service=sender, state="running", pid=1, clock="realtime",
                                                 msgs_in=1, msgs_out=1, rejects=0, uptime_s=1.0),
        m.ParamRequest: lambda: m.ParamRequest(**h, op="get", service="nobody", name="x"),
        m.ParamReply: lambda: m.ParamReply(**h, request_seq=1, requester="operator", name="x", value=1, ok=True),
        m.SwapRequest: lambda: m.SwapRequest(**h, service="pilot"),
        m.SwapReply: lambda: m.SwapReply(**h, service="pilot", ok=True),
        m.Tick: lambda: m.Tick(**h, tick=20, dt=0.05),
        m.TickDone: lambda: m.TickDone(**h, tick=20),
    }[model]()


def _big_fuzzy() -> FuzzyMsg:
    return FuzzyMsg(lo=(-123.45678901234567,) * 6, hi=(123.45678901234567,) * 6)


def maximal(path: str) -> m.Msg:
    """The largest valid message of a topic with long lists, strings or maps: every list at
    its limit, every string as long as allowed, every number as long as JSON writes it."""
    Fb, S = _big_fuzzy(), "x" * 64
    h = dict(stamp=1.2345678901234567e9, sender=S, seq=10 ** 15)

    def sighting(c):
        return m.LandmarkSighting(code=c, distance=Fb, heading=Fb, source="memory", imprecision=0.123456789012345,
                                  elevation=-0.123456789012345)

    codes = range(m.label.MIN_CODE, m.label.MAX_CODE + 1)
    many = {
        "base/labels": lambda: m.LabelDetections(**h, width=m.MAX_FRAME_SIDE, height=m.MAX_FRAME_SIDE, pan=-3.1,
                                                 tilt=1.2, hfov=1.2345678901234567, detections=tuple(
            m.LabelDetection(code=30, u=-1234.5678901234567, v=-1234.5678901234567, top_v=-1234.5678901234567,
                             bottom_v=-1234.5678901234567, bar_height_px=1234.5678901234567,
                             bar_width_px=1234.5678901234567, cos_view=0.12345678901234567,
                             skew=-1.2345678901234567, contrast=123.45678901234567,
                             bars_u=(-1234.5678901234567, -1234.5678901234567))
            for _ in range(4 * m.MAX_LANDMARKS))),
        "vision/sightings": lambda: m.Sightings(**h, sightings=tuple(sighting(c) for c in codes), pan=-3.1, tilt=1.2),
        "visual_memory/obstacles": lambda: m.Obstacles(**h, points=tuple(
            m.ObstaclePoint(x=Fb, y=Fb, normal=-3.1234567890123456) for _ in range(m.MAX_OBSTACLE_POINTS))),
        "map_manager/snapshot": lambda: m.MapSnapshot(
            **h, regions=((30, 29, 28),) * m.MAX_REGIONS,
            arcs=(m.Arc(a=(30, 29, 28), b=(30, 29, 27), edge=(30, 29), cost=-1.2345678901234567e-05),) * m.MAX_ARCS,
            beta_units=((30, 29, 28, 27),) * m.MAX_BETA_UNITS, blocked=((30, 29),) * m.MAX_EDGES,
            located=tuple(codes), refused=10 ** 15),
        "*/param_reply": lambda: m.ParamReply(**h, request_seq=10 ** 15, requester=S, name="n" * m.MAX_KEY,
                                              value='"' * m.MAX_PARAM_TEXT, ok=False, error='"' * m.MAX_PARAM_TEXT),
        "clock/tick": lambda: m.Tick(**h, tick=10 ** 15, dt=0.05, manifest={
            f"k{i}".ljust(m.MAX_KEY, "k"): m.MAX_PER_TICK for i in range(m.MAX_MANIFEST_KEYS)}),
        "*/done": lambda: m.TickDone(**h, tick=10 ** 15, published={
            f"k{i}".ljust(m.MAX_KEY, "k"): m.MAX_PER_TICK for i in range(m.MAX_MANIFEST_KEYS)}),
        "*/status": lambda: m.ServiceStatus(
            **h, service=S, state="running", pid=10 ** 9, clock="realtime", msgs_in=10 ** 15, msgs_out=10 ** 15,
            rejects=10 ** 15, rejects_by_reason={f"r{i}".ljust(64, "r"): 10 ** 15 for i in range(m.MAX_REASONS)},
            counters={f"c{i}".ljust(64, "c"): 10 ** 15 for i in range(m.MAX_REASONS)}, uptime_s=1.2345678901234567e9),
        "*/map_request": lambda: m.MapRequest(**h, request_id=10 ** 15, kind="diverting_target", target=30,
                                              codes=tuple(codes), avoid=((30, 29),) * m.MAX_AVOID, toward=-3.0),
        "map_manager/reply": lambda: m.MapReply(
            **h, request_id=10 ** 15, requester=S, kind="diverting_target", quality=0.5,
            diverting=m.DivertingTarget(kind="edge", left=1, right=2, heading=1.0, code=3, reason='"' * m.MAX_TEXT,
                                        avoided=((30, 29),) * (m.MAX_AVOID + 1))),
        "*/param": lambda: m.ParamRequest(**h, op="set", service=S, name="n" * 64, value='"' * m.MAX_PARAM_TEXT),
    }
    for same in ("visual_memory/sightings", "map_manager/locations"):
        many[same] = many["vision/sightings"]
    return many[path]()


BOUNDED_TOPICS = ("base/labels", "vision/sightings", "visual_memory/sightings", "map_manager/locations", "visual_memory/obstacles",
                  "map_manager/snapshot", "*/param_reply", "clock/tick", "*/done", "*/status", "*/map_request",
                  "map_manager/reply", "*/param")


class Sink(Service):
    """A service that subscribes to every topic and keeps what it is handed."""

    name = "sink"
    inputs = tuple(p for p in keys.TOPICS if p != "*/param")   # every node takes */param itself
    outputs = ()

    def __init__(self):
        super().__init__()
        self.got: list[tuple[str, str, m.Msg]] = []

    def on_message(self, ctx, topic, sender, msg, payload):
        self.got.append((topic, sender, msg))


def sender_of(path: str) -> str:
    svc = path.split("/")[0]
    return "fuzzer" if svc == "*" else svc


def key_of(path: str, robot: str = "r1") -> str:
    svc, name = path.split("/")
    return keys.key(robot, sender_of(path), name)


# ------------------------------------------------------------ strategies
_NASTY_NUMBERS = [math.nan, math.inf, -math.inf, 1e308, -1e308, 2 ** 64, -(2 ** 63), 0, -1, 1e-320, 10 ** 40]
json_values = st.recursive(
    st.none() | st.booleans() | st.integers(min_value=-(2 ** 70), max_value=2 ** 70)
    | st.floats(allow_nan=False, allow_infinity=False) | st.text(max_size=40),
    lambda kids: st.lists(kids, max_size=6) | st.dictionaries(st.text(max_size=12), kids, max_size=6),
    max_leaves=30)
nasty_values = (st.sampled_from(_NASTY_NUMBERS) | json_values | st.text(min_size=200, max_size=3000)
                | st.lists(st.integers(), min_size=40, max_size=200))


def _dumps(v) -> bytes:
    return json.dumps(v, allow_nan=True).encode()   # NaN and Infinity as JavaScript writes them


@st.composite
def mutated(draw, path: str) -> bytes:
    """A valid message of the topic's model with one field (or a new one) set to something hostile."""
    topic = keys.TOPICS[path]
    d = json.loads(example(topic.model, sender_of(path)).model_dump_json())
    field = draw(st.sampled_from(sorted(d) + ["unexpected"]))
    d[field] = draw(nasty_values)
    return _dumps(d)


def payloads(path: str):
    """Hostile payloads for a topic: random bytes, any JSON, broken JSON, mutated valid messages,
    a valid message under another sender, a payload over the topic's size limit."""
    topic = keys.TOPICS[path]
    good = example(topic.model, sender_of(path)).model_dump_json().encode()
    other = example(topic.model, "intruder").model_dump_json().encode()
    return st.one_of(
        st.binary(max_size=300),
        json_values.map(_dumps),
        st.integers(min_value=1, max_value=len(good) - 1).map(lambda i: good[:i]),
        mutated(path),
        st.just(other),
        st.just(b" " * (topic.max_bytes + 1) if not topic.binary else good),
        st.just(b"[" * 20000),
    )


chunk = st.text(alphabet="abcdefghijklmnopqrstuvwxyz_-0123456789", min_size=1, max_size=20)
hostile_keys = st.one_of(
    st.builds(lambda r, s, t: f"qnav/{r}/{s}/{t}", st.just("r1"), chunk, chunk),              # unknown topic
    st.builds(lambda s, t: f"qnav/r1/{s}/{t}", chunk, st.sampled_from(["bid", "nav_bid", "status", "map_request"])),
    st.builds(lambda s: f"qnav/r1/{s}/x/y", chunk),                                          # too deep
    st.sampled_from(sorted(key_of(p) for p in keys.TOPICS)),
)
