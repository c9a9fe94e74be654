"""``qnav foxglove``: live traffic to the Foxglove app over its WebSocket
protocol (foxglove-sdk's server, the viz extra).

A bus client like ``qnav tap``: it validates every message and serves the
valid ones, one Foxglove channel per key, the key as the topic:

- a camera frame's pixels as Foxglove's image (``<key>``, schema
  ``foxglove.RawImage``, protobuf: the Image panel shows the camera), its
  header on ``<key>/header`` (JSON);
- every other message as JSON with its model's JSON Schema (schema
  ``qnav.<Model>``, as in ``qnav record``'s MCAP files), so the Plot panel
  draws bids (``.value``), decisions and the target's imprecision over time,
  and the Raw Messages panel shows sightings, the map and statuses.

The egocentric map that ``qnav rerun`` draws is on ``ego/map`` as
``foxglove.SceneUpdate`` (protobuf) in frame ``ego`` (REP 103: x forward,
y left, metres; the 3D panel, display frame ``ego``, looking down): one
entity a source (``vision``, ``memory``, ``map``: each landmark's fuzzy
region, the annular sector of its distance and heading supports, as a
loop, its core as a sphere, its code as a label; Vision blue, the Visual
Memory amber, the Map Manager green), ``triangles`` (the Map Manager's
regions between the located landmarks' cores, grey), ``blocked`` (blocked
edges, red) and ``obstacles`` (remembered bumps).  Each message replaces
its entity, so the panel shows the latest of each.

Open Foxglove, "Open connection", Foxglove WebSocket, ``ws://HOST:PORT``
(default ``ws://127.0.0.1:8765``).
"""
from __future__ import annotations

import json
import math
import queue
import sys
import time

from services.core.fuzzy import mid

from .live import decode_sample, stop_event, until_stopped
from .recorder import RAW_IMAGE, RAW_IMAGE_FDS, raw_image


EGO_TOPIC = "ego/map"
EGO_FRAME = "ego"
SOURCES = {"vision/sightings": "vision", "visual_memory/sightings": "memory", "map_manager/locations": "map"}
COLORS = {"vision": (80, 200, 255), "memory": (255, 200, 60), "map": (120, 255, 120), "triangles": (160, 160, 160),
          "blocked": (255, 60, 60), "obstacles": (255, 80, 80)}  # as qnav rerun's


def ego_xy(distance: float, heading: float) -> tuple[float, float]:
    """Egocentric polar to frame ``ego`` (x forward, y left)."""
    return (distance * math.cos(heading), distance * math.sin(heading))


def ego_sector(d_lo: float, d_hi: float, h_lo: float, h_hi: float, n: int = 8) -> list[tuple[float, float]]:
    """The outline of an annular sector (a loop: the last point joins the first)."""
    hs = [h_lo + (h_hi - h_lo) * i / n for i in range(n + 1)]
    return [ego_xy(d_hi, h) for h in hs] + [ego_xy(max(d_lo, 0.0), h) for h in reversed(hs)]


class EgoMap:
    """The egocentric map as Foxglove scene entities (``m``: foxglove.messages)."""

    def __init__(self, m) -> None:
        self.m = m
        self.located: dict[int, tuple[float, float]] = {}

    def _color(self, name: str):
        r, g, b = COLORS[name]
        return self.m.Color(r=r / 255, g=g / 255, b=b / 255, a=1.0)

    def _line(self, kind: str, pts, color, thickness: float = 0.02):
        m = self.m
        return m.LinePrimitive(type=getattr(m.LinePrimitiveLineType, kind), thickness=thickness, scale_invariant=False,
                               points=[m.Point3(x=x, y=y, z=0.0) for x, y in pts], color=color)

    def _pose(self, x: float, y: float, z: float = 0.0):
        m = self.m
        return m.Pose(position=m.Vector3(x=x, y=y, z=z), orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))

    def _sphere(self, x: float, y: float, d: float, color):
        return self.m.SpherePrimitive(pose=self._pose(x, y), size=self.m.Vector3(x=d, y=d, z=d), color=color)

    def _entity(self, eid: str, stamp: float, **prims):
        m = self.m
        sec = math.floor(stamp)
        return m.SceneEntity(timestamp=m.Timestamp(int(sec), min(999_999_999, int((stamp - sec) * 1e9))),
                             frame_id=EGO_FRAME, id=eid, **prims)

    def update(self, path: str, msg):
        """The SceneUpdate for one message (None: the message is not part of the map)."""
        if path in SOURCES:
            return self._sightings(SOURCES[path], msg)
        if path == "map_manager/snapshot":
            return self._snapshot(msg)
        if path == "visual_memory/obstacles":
            c = self._color("obstacles")
            spheres = [self._sphere(mid(p.x), mid(p.y), 0.1, c) for p in msg.points]
            return self.m.SceneUpdate(entities=[self._entity("obstacles", msg.stamp, spheres=spheres)])
        return None

    def _sightings(self, source: str, msg):
        c = self._color(source)
        lines, spheres, texts, cores = [], [], [], {}
        for s in msg.sightings:
            lines.append(self._line("LineLoop", ego_sector(s.distance.lo[0], s.distance.hi[0], s.heading.lo[0],
                                                          s.heading.hi[0]), c))
            x, y = cores[s.code] = ego_xy(mid(s.distance), mid(s.heading))
            spheres.append(self._sphere(x, y, 0.12, c))
            texts.append(self.m.TextPrimitive(pose=self._pose(x, y, 0.15), billboard=True, font_size=14.0,
                                              scale_invariant=True, color=c, text=str(s.code)))
        if source == "map":
            self.located = cores
        return self.m.SceneUpdate(entities=[self._entity(source, msg.stamp, lines=lines, spheres=spheres,
                                                         texts=texts)])

    def _snapshot(self, msg):
        at = self.located
        tri = [self._line("LineLoop", [at[a], at[b], at[c]], self._color("triangles"))
               for a, b, c in msg.regions if {a, b, c} <= set(at)]
        blocked = [(at[a], at[b]) for a, b in msg.blocked if {a, b} <= set(at)]
        lines = [self._line("LineList", [p for e in blocked for p in e], self._color("blocked"), 0.06)] if blocked else []
        return self.m.SceneUpdate(entities=[self._entity("triangles", msg.stamp, lines=tri),
                                            self._entity("blocked", msg.stamp, lines=lines)])


class FoxgloveBridge:
    """Turns validated qnav messages into Foxglove channel logs (``fg``: the foxglove module)."""

    def __init__(self, fg) -> None:
        self.fg = fg
        self.channels: dict[str, object] = {}
        self.logged = 0
        self.rejected = 0
        self.ego = EgoMap(fg.messages)
        self._ego_channel = None

    def _channel(self, topic: str, schema_name: str, encoding: str, schema_encoding: str, data: bytes):
        ch = self.channels.get(topic)
        if ch is None:
            schema = self.fg.Schema(name=schema_name, encoding=schema_encoding, data=data)
            ch = self.channels[topic] = self.fg.Channel(topic, schema=schema, message_encoding=encoding)
        return ch

    def handle(self, key: str, payload: bytes, attachment: bytes | None, recv_ns: int | None = None) -> None:
        d = decode_sample(key, payload, attachment)
        if not d.ok:
            self.rejected += 1
            return
        t = recv_ns or time.time_ns()
        model = d.topic.model
        header = attachment if d.topic.binary else payload
        if d.topic.binary:
            msg = d.msg
            if len(payload) != msg.width * msg.height:
                self.rejected += 1
                return
            self._channel(key, RAW_IMAGE, "protobuf", "protobuf", RAW_IMAGE_FDS).log(
                raw_image(msg.stamp, msg.width, msg.height, payload), log_time=t)
            key = key + "/header"
        self._channel(key, f"qnav.{model.__name__}", "json", "jsonschema",
                      json.dumps(model.model_json_schema()).encode()).log(header, log_time=t)
        self.logged += 1
        if not d.topic.binary:
            scene = self.ego.update(f"{key.split('/')[2]}/{d.topic.name}", d.msg)
            if scene is not None:
                if self._ego_channel is None:
                    self._ego_channel = self.fg.channels.SceneUpdateChannel(EGO_TOPIC)
                self._ego_channel.log(scene, log_time=t)


def cmd_foxglove(a) -> int:
    import importlib.util
    import warnings

    if importlib.util.find_spec("foxglove") is None:
        print("qnav foxglove: needs foxglove-sdk, the viz extra: pip install 'qnav[viz]' (uv run installs it for "
              "development)", file=sys.stderr)
        return 2
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        import foxglove

    bus = a.bus.open(f"qnav {a.cmd}")  # first: no server when no router answers
    try:
        server = foxglove.start_server(name="qnav", host=a.host, port=a.port)
    except Exception as e:
        bus.close()
        print(f"qnav foxglove: cannot serve on {a.host}:{a.port}: {e}", file=sys.stderr)
        return 2
    bridge = FoxgloveBridge(foxglove)
    stop = stop_event()
    q: queue.Queue = queue.Queue(maxsize=10_000)

    def put(k, p, at) -> None:
        try:
            q.put_nowait((time.time_ns(), k, p, at))
        except queue.Full:  # a slow viewer never grows this process
            bridge.rejected += 1

    try:
        bus.subscribe(a.keyexpr, put)
        print(f"qnav foxglove: {a.keyexpr} on ws://{a.host}:{server.port} (Foxglove: Open connection, "
              f"Foxglove WebSocket)", file=sys.stderr, flush=True)
        for t, k, p, at in until_stopped(q, stop, a.duration):
            try:
                bridge.handle(k, p, at, t)
            except Exception as e:  # one odd message never stops the bridge
                print(f"qnav foxglove: {k}: {e}", file=sys.stderr)
    finally:
        bus.close()
        server.stop()
    print(f"qnav foxglove: served {bridge.logged} messages on {len(bridge.channels)} channels "
          f"({bridge.rejected} invalid or dropped)", file=sys.stderr, flush=True)
    return 0
