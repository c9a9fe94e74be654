"""The Map Manager as a service (paper section 5.1).

It consumes the viewframes - Vision's sightings and the Visual Memory's -
feeds them to :class:`~services.map_manager.mapcore.MapCore`, and publishes
the fuzzy egocentric location of every located landmark (seen or computed
through the beta-coefficient network) and, when it changes, a snapshot of
the map.  It answers diverting-target and quality requests (request and
reply topics, so lockstep runs stay deterministic; in real time also as a
Zenoh queryable, ``qnav/<robot>/map_manager/query/map_request``, whose
``snapshot`` sibling gives tools and other agents the latest map) and takes the
Pilot's blocked-edge reports.
"""
from __future__ import annotations

import logging
import math

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import (Arc, BlockedEdge, DivertingTarget, LandmarkSighting, MapReply, MapRequest, MapSnapshot,
                              Obstacles, Sightings)
from services.core.fuzzy import Fuzzy, imprecision, mid, wrap_atan2
from services.core.landmarks import Landmarks
from services.core.robot import half_side, label_scales_field
from services.map_manager.mapcore import DEFAULTS, MapCore
from services.runtime.service import Context, Service


class MapManagerParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    vision_fresh_s: float = Field(default=0.25, gt=0, description="a Vision sighting this recent is in the viewframe")
    memory_fresh_s: float = Field(default=0.5, gt=0, description="... a Visual Memory one")
    snapshot_period_s: float = Field(default=1.0, gt=0, description="publish the snapshot at least this often")
    core: dict = Field(default_factory=dict, description=f"MapCore parameters: {', '.join(sorted(DEFAULTS))}")
    label_scales: dict[str, float] = label_scales_field()


class MapManager(Service):
    name = "map_manager"
    inputs = ("vision/sightings", "visual_memory/sightings", "visual_memory/obstacles", "pilot/blocked_edge",
              "*/map_request")
    outputs = ("locations", "reply", "snapshot")
    period = 0.1
    Params = MapManagerParams
    queries = ("map_request", "snapshot")

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self.core = MapCore(self.p.core, half_side=lambda code: half_side(code, self.p.label_scales))
        # each message is a whole viewframe of its stream
        self.landmarks = Landmarks({"vision": "vision_fresh_s", "memory": "memory_fresh_s"}, params=self.p, frames=True)
        self.requests: list[tuple[str, MapRequest]] = []
        self._last_snapshot: MapSnapshot | None = None
        self._snapshot_due = 0.0
        self.answered = 0
        self.bumps_until = -math.inf  # route_bumps "blocked": the metric route goes round bumps until then

    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, Sightings):
            self.landmarks.take(ctx.now, topic, msg.sightings)
        elif isinstance(msg, Obstacles):
            if self.core.p["route_bumps"] or self.core.p["bump_walls"] or self.core.p["close_ends"]:  # only the
                # metric route and the closing of a wall's end read them
                self.core.bumps = [(mid(o.x), mid(o.y)) for o in msg.points]
                self.core.bump_normals = [o.normal for o in msg.points]
        elif isinstance(msg, BlockedEdge):
            self.core.block_edge(msg.a, msg.b)
        elif isinstance(msg, MapRequest):
            self.requests.append((sender, msg))

    def viewframe(self, now: float) -> dict[int, tuple[Fuzzy, Fuzzy]]:
        """The fresh view: the Visual Memory's, with what Vision sees now over it."""
        return {code: (s.distance, s.heading) for code, s in self.landmarks.view(now).items()}

    def on_tick(self, ctx: Context) -> None:
        self.core.update(self.viewframe(ctx.now))
        out = []
        for code, (d, h) in sorted(self.core.locations().items()):
            out.append(LandmarkSighting(code=code, distance=d.to_msg(), heading=h.to_msg(), source="map",
                                        imprecision=min(1.0, imprecision(d, h))))
        ctx.publish("locations", Sightings, sightings=tuple(out))
        for sender, req in self.requests:
            self.answer(ctx, sender, req, self.use_bumps(ctx.now, req))
        self.requests.clear()
        self.publish_snapshot(ctx)

    def use_bumps(self, now: float, req: MapRequest) -> bool:
        """route_bumps "blocked": a request saying the way was blocked starts
        ``route_bumps_hold_s`` in which the metric route goes round bumps."""
        if self.core.p["route_bumps"] != "blocked":
            return False  # never (False), or always, which the core's own option says (True)
        if req.kind == "diverting_target" and req.blocked:
            self.bumps_until = now + float(self.core.p["route_bumps_hold_s"])
        return now <= self.bumps_until

    def reply_fields(self, sender: str, req: MapRequest, bumps: bool = False) -> dict:
        self.answered += 1
        if req.kind == "quality":
            return dict(request_id=req.request_id, requester=sender, kind="quality",
                        quality=float(min(1.0, max(0.0, self.core.quality(list(req.codes))))))
        if req.target is None:
            dt = DivertingTarget(kind="none", reason="no target given")
        else:
            dt = self.diverting(req.target, req.avoid, req.toward, req.skip, req.crossed, req.shortcut, bumps,
                                req.blocked)
        return dict(request_id=req.request_id, requester=sender, kind="diverting_target", diverting=dt)

    def answer(self, ctx: Context, sender: str, req: MapRequest, bumps: bool = False) -> None:
        ctx.publish("reply", MapReply, **self.reply_fields(sender, req, bumps))

    def on_query(self, ctx: Context, name: str, request):
        if name == "map_request":
            return MapReply, self.reply_fields(request.sender, request, self.use_bumps(ctx.now, request))
        if name == "snapshot" and self._last_snapshot is not None:
            return MapSnapshot, self._last_snapshot.model_dump(exclude={"stamp", "sender", "seq"})
        return None

    def diverting(self, target: int, avoid=(), toward: float | None = None, skip=(), crossed=None,
                  shortcut: bool = False, bumps: bool = False, blocked_way: bool = False) -> DivertingTarget:
        r = self.core.diverting_target(target, avoid, toward, skip, crossed, shortcut, bumps, blocked_way)
        if self.core.last_closed:
            end, other = self.core.last_closed
            logging.getLogger(f"qnav.{self.name}").info(
                "blocked at %s's end of the wall %s-%s: that end closed, the way round is by %s", end, end, other, other)
        avoided = tuple((int(a), int(b)) for a, b in r.get("avoided", ()))
        kind = r.get("kind")
        if kind == "edge":
            return DivertingTarget(kind="edge", left=int(r["left"]), right=int(r["right"]), avoided=avoided)
        if kind == "direction":
            h = wrap_atan2(r["heading"])
            return DivertingTarget(kind="direction", heading=h, reason=str(r.get("reason", "")), avoided=avoided)
        if kind == "landmark":
            return DivertingTarget(kind="landmark", code=int(r["code"]), avoided=avoided)
        return DivertingTarget(kind="none", reason=str(r.get("reason", "")), avoided=avoided)

    def publish_snapshot(self, ctx: Context) -> None:
        snap = self.core.snapshot()
        regions = [tuple(int(v) for v in r) for r in snap["regions"]]
        arcs = tuple(Arc(a=regions[a["regions"][0]], b=regions[a["regions"][1]],
                         edge=(int(a["edge"][0]), int(a["edge"][1])),
                         cost=None if a["cost"] == "inf" else float(a["cost"])) for a in snap["arcs"])
        fields = dict(regions=tuple(regions), arcs=arcs,
                      beta_units=tuple((*(int(v) for v in u["abc"]), int(u["d"])) for u in snap["beta_units"]),
                      blocked=tuple(tuple(int(v) for v in e) for e in snap["blocked"]),
                      located=tuple(int(c) for c in snap["located"]), refused=int(snap["refused_total"]))
        last = self._last_snapshot
        changed = last is None or any(getattr(last, k) != v for k, v in fields.items())
        if changed or ctx.now >= self._snapshot_due:
            self._last_snapshot = ctx.publish("snapshot", MapSnapshot, **fields)
            self._snapshot_due = ctx.now + self.p.snapshot_period_s

    def status_extra(self) -> dict[str, int]:
        return {"answered": self.answered}
