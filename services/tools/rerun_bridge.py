"""``qnav rerun``: live traffic to the Rerun viewer, or to an ``.rrd`` file.

A bus client like ``qnav tap``: it validates every message and logs what it
can draw.  Entities (2D views are egocentric and top-down: forward is up,
left is left, metres):

- ``camera/image`` the camera frame (JPEG, ``--jpeg-quality``; 0: raw), ``camera/detections`` Vision's
  sightings drawn on it (a box over the heading support, labelled with the
  code and the distance core);
- ``ego/<source>/regions`` and ``ego/<source>/cores``: each landmark's fuzzy
  region (the annular sector of its distance and heading supports) and its
  core, for Vision, the Visual Memory and the Map Manager's located
  landmarks; ``ego/map/triangles`` the Map Manager's regions drawn between
  the located landmarks' cores, ``ego/map/blocked`` blocked edges;
  ``ego/obstacles`` remembered bumps;
- ``odom/path`` and ``odom/robot``: the believed pose, the odometry cores
  integrated from the first message (the robot has no map frame);
- ``bids/robot/<resource>/<bidder>``, ``bids/nav/<resource>/<bidder>``:
  every bid over time; ``decisions/<level>/<resource>`` the winning value;
  ``target/imprecision``; ``status/<service>/rejects``.

The recording carries a blueprint (:func:`blueprint`): the viewer opens on
those views instead of a grid of one plot per entity.

Time is the messages' ``stamp`` on timeline ``stamp`` (a timestamp for wall
clock stamps, a duration for simulated seconds).  The true pose of a
simulated robot is not on the bus and is not drawn.

Analytics: rerun 0.41 has no variable that turns them off (only
``FORCE_RERUN_ANALYTICS`` that forces them on); the opt-out is the
``analytics.json`` under the user's config directory (``rerun analytics
disable`` writes it).  The bridge points ``XDG_CONFIG_HOME`` and
``XDG_DATA_HOME`` of its own process (and of a viewer it spawns) at a
temporary directory whose ``rerun/analytics.json`` says disabled, and
removes it at exit; the user's own files are never touched.
"""
from __future__ import annotations

import atexit
import json
import math
import os
import queue
import shutil
import sys
import tempfile

from services.core.fuzzy import mid


from .live import decode_sample, stop_event, until_stopped

JPEG_QUALITY = 75  # camera frames stored as JPEG (a 20 s run: 62 MB raw; see the README)

SOURCES = {"vision/sightings": "vision", "visual_memory/sightings": "memory", "map_manager/locations": "map"}
COLORS = {"vision": (80, 200, 255), "memory": (255, 200, 60), "map": (120, 255, 120)}


def analytics_off_env(d: str) -> dict[str, str]:
    """Write a rerun configuration with analytics disabled under ``d``; the variables that select it."""
    import uuid

    conf = os.path.join(d, "rerun", "analytics.json")
    os.makedirs(os.path.dirname(conf), exist_ok=True)
    with open(conf, "w") as f:  # the whole record: rerun replaces one it cannot parse by an enabled default
        json.dump({"analytics_enabled": False, "analytics_id": uuid.uuid4().hex, "metadata": {},
                   "config_file_path": conf, "data_dir_path": os.path.join(d, "rerun", "analytics")}, f)
    return {"XDG_CONFIG_HOME": d, "XDG_DATA_HOME": d}


def disable_rerun_analytics() -> str:
    """Point this process's rerun configuration at a temporary one with analytics disabled."""
    d = tempfile.mkdtemp(prefix="qnav-rerun-")
    os.environ.update(analytics_off_env(d))
    os.environ.pop("FORCE_RERUN_ANALYTICS", None)
    atexit.register(shutil.rmtree, d, True)
    return d


def _xy(distance: float, heading: float) -> tuple[float, float]:
    """Egocentric polar to the top-down view: forward up, left left."""
    return (-distance * math.sin(heading), -distance * math.cos(heading))


def sector(d_lo: float, d_hi: float, h_lo: float, h_hi: float, n: int = 8) -> list[tuple[float, float]]:
    """The closed outline of an annular sector."""
    hs = [h_lo + (h_hi - h_lo) * i / n for i in range(n + 1)]
    pts = [_xy(d_hi, h) for h in hs] + [_xy(max(d_lo, 0.0), h) for h in reversed(hs)]
    return pts + [pts[0]]


def _core(f) -> float:
    return mid(f)


def blueprint():
    """The viewer's layout: the camera with Vision's detections and the
    egocentric map (fuzzy regions of Vision, the Visual Memory and the Map
    Manager, the triangles, blocked edges and obstacles) on the left; the
    bids and the decision of each resource and level as timelines in the
    middle; the believed path and the target's imprecision on the right."""
    import rerun.blueprint as rrb

    def series(name: str, *paths: str):
        return rrb.TimeSeriesView(name=name, origin="/", contents=[f"+ /{p}" for p in paths])

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(name="camera and Vision's detections", origin="/camera"),
                rrb.Spatial2DView(name="egocentric map (forward up, metres)", origin="/ego"),
            ),
            rrb.Vertical(
                series("motion: robot-level bids and the Coordinator's winner", "bids/robot/motion/**",
                       "decisions/robot/motion"),
                series("camera: robot-level bids and the Coordinator's winner", "bids/robot/camera/**",
                       "decisions/robot/camera"),
                series("motion: navigation bids and the Communicator's winner", "bids/nav/motion/**",
                       "decisions/nav/motion"),
                series("camera: navigation bids and the Communicator's winner", "bids/nav/camera/**",
                       "decisions/nav/camera"),
            ),
            rrb.Vertical(
                rrb.Spatial2DView(name="believed path (odometry)", origin="/odom"),
                rrb.Tabs(series("target imprecision", "target/**"), series("rejected messages", "status/**")),
            ),
            column_shares=[2, 2, 1],
        ),
        collapse_panels=True,
    )


class Bridge:
    """Turns validated qnav messages into rerun log calls."""

    def __init__(self, rr, jpeg_quality: int = JPEG_QUALITY) -> None:
        self.rr = rr
        self.jpeg_quality = jpeg_quality  # 0: frames stored raw
        self.wall: bool | None = None
        self.pose = [0.0, 0.0, 0.0]  # x forward, y left, yaw (first odometry frame)
        self.path: list[tuple[float, float]] = []
        self.located: dict[int, tuple[float, float]] = {}
        self.logged = 0

    def _time(self, stamp: float) -> None:
        if self.wall is None:
            self.wall = stamp > 1e8
        if self.wall:
            self.rr.set_time("stamp", timestamp=stamp)
        else:
            self.rr.set_time("stamp", duration=stamp)

    def handle(self, key: str, payload: bytes, attachment: bytes | None) -> None:
        d = decode_sample(key, payload, attachment)
        if not d.ok:
            return
        msg, topic = d.msg, d.topic
        path = f"{key.split('/')[2]}/{topic.name}"
        self._time(msg.stamp)
        rr = self.rr
        name = topic.name
        if topic.binary:
            import numpy as np

            if len(payload) == msg.width * msg.height:
                img = rr.Image(np.frombuffer(payload, np.uint8).reshape(msg.height, msg.width))
                rr.log("camera/image", img.compress(jpeg_quality=self.jpeg_quality) if self.jpeg_quality else img)
                self.frame = msg
        elif name in ("bid", "nav_bid"):
            level = "robot" if name == "bid" else "nav"
            rr.log(f"bids/{level}/{msg.resource}/{msg.origin or msg.bidder}", rr.Scalars(msg.value))
        elif name == "decision":
            level = "robot" if path.startswith("coordinator") else "nav"
            rr.log(f"decisions/{level}/{msg.resource}", rr.Scalars(msg.value if msg.value is not None else 0.0))
        elif path in SOURCES:
            self._sightings(SOURCES[path], msg)
            if path == "vision/sightings":
                self._detections(msg)
        elif path == "map_manager/snapshot":
            self._snapshot(msg)
        elif path == "visual_memory/obstacles":
            rr.log("ego/obstacles", rr.Points2D([_xy(math.hypot(_core(p.x), _core(p.y)),
                                                     math.atan2(_core(p.y), _core(p.x))) for p in msg.points],
                                                colors=[(255, 80, 80)], radii=0.05))
        elif path == "base/odom":
            self._odom(msg)
        elif path == "target_tracker/tracking":
            rr.log("target/imprecision", rr.Scalars(msg.imprecision))
        elif name == "status":
            rr.log(f"status/{msg.service}/rejects", rr.Scalars(float(msg.rejects)))
        else:
            return
        self.logged += 1

    def _sightings(self, source: str, msg) -> None:
        rr = self.rr
        strips, cores, labels = [], [], []
        for s in msg.sightings:
            strips.append(sector(s.distance.lo[0], s.distance.hi[0], s.heading.lo[0], s.heading.hi[0]))
            cores.append(_xy(_core(s.distance), _core(s.heading)))
            labels.append(str(s.code))
        rr.log(f"ego/{source}/regions", rr.LineStrips2D(strips, colors=[COLORS[source]]))
        rr.log(f"ego/{source}/cores", rr.Points2D(cores, labels=labels, colors=[COLORS[source]], radii=0.06))
        if source == "map":
            self.located = {int(lb): c for lb, c in zip(labels, cores)}

    def _detections(self, msg) -> None:
        f = getattr(self, "frame", None)
        if f is None or msg.pan is None:
            return
        rr = self.rr
        half = math.tan(f.hfov / 2)

        def px(h: float) -> float:
            rel = max(-1.5, min(1.5, h - msg.pan))
            return f.width / 2 - math.tan(rel) / half * f.width / 2

        mins, sizes, labels = [], [], []
        for s in msg.sightings:
            x0, x1 = sorted((px(s.heading.lo[0]), px(s.heading.hi[0])))
            mins.append((x0, f.height * 0.1))
            sizes.append((max(2.0, x1 - x0), f.height * 0.8))
            labels.append(f"{s.code} {_core(s.distance):.2f} m")
        rr.log("camera/detections", rr.Boxes2D(mins=mins, sizes=sizes, labels=labels, colors=[(80, 200, 255)]))

    def _snapshot(self, msg) -> None:
        rr = self.rr
        tri = [[self.located[a], self.located[b], self.located[c], self.located[a]]
               for a, b, c in msg.regions if {a, b, c} <= set(self.located)]
        rr.log("ego/map/triangles", rr.LineStrips2D(tri, colors=[(160, 160, 160)]))
        blocked = [[self.located[a], self.located[b]] for a, b in msg.blocked if {a, b} <= set(self.located)]
        rr.log("ego/map/blocked", rr.LineStrips2D(blocked, colors=[(255, 60, 60)], radii=0.03))

    def _odom(self, msg) -> None:
        x, y, yaw = self.pose
        dx, dy, dyaw = _core(msg.dx), _core(msg.dy), _core(msg.dyaw)
        x += dx * math.cos(yaw) - dy * math.sin(yaw)
        y += dx * math.sin(yaw) + dy * math.cos(yaw)
        self.pose = [x, y, yaw + dyaw]
        pt = (-y, -x)
        if not self.path or math.dist(self.path[-1], pt) > 0.02:
            self.path.append(pt)
            self.rr.log("odom/path", self.rr.LineStrips2D([self.path[-2000:]], colors=[(60, 140, 255)]))
        self.rr.log("odom/robot", self.rr.Points2D([pt], radii=0.15, colors=[(255, 120, 0)]))


def cmd_rerun(a) -> int:
    if not a.save and not a.serve and not a.spawn:
        print("qnav rerun: give --save FILE.rrd, --serve or --spawn", file=sys.stderr)
        return 2
    import importlib.util

    if importlib.util.find_spec("rerun") is None:
        print("qnav rerun: needs rerun-sdk, the viz extra: pip install 'qnav[viz]' (uv run installs it for "
              "development)", file=sys.stderr)
        return 2
    disable_rerun_analytics()  # before rerun is imported
    import rerun as rr

    bp = blueprint()
    rr.init("qnav", spawn=bool(a.spawn), default_blueprint=bp)
    if a.save:
        rr.save(a.save, default_blueprint=bp)
    if a.serve:
        url = rr.serve_grpc(grpc_port=a.grpc_port, default_blueprint=bp)
        print(f"qnav rerun: serving on {url} (open it with: rerun {url})", file=sys.stderr, flush=True)
    bridge = Bridge(rr, jpeg_quality=a.jpeg_quality)
    stop = stop_event()
    q: queue.Queue = queue.Queue()
    bus = a.bus.open(f"qnav {a.cmd}")
    try:
        bus.subscribe(a.keyexpr, lambda k, p, at: q.put((k, p, at)))
        print(f"qnav rerun: {a.keyexpr}", file=sys.stderr, flush=True)
        for k, p, at in until_stopped(q, stop, a.duration):
            try:
                bridge.handle(k, p, at)
            except Exception as e:  # one odd message never stops the bridge
                print(f"qnav rerun: {k}: {e}", file=sys.stderr)
    finally:
        bus.close()
        rr.disconnect()
    print(f"qnav rerun: logged {bridge.logged} messages", file=sys.stderr, flush=True)
    return 0
