"""The Pilot system (paper section 4.1): executive for motion.

It offers the motion service: the Coordinator engages it with the winning
motion action (move(direction), stop), which it turns into velocity
commands for the robot base within its speed limits; when no live decision
holds, it sends nothing and the base's watchdog stops the robot.

It avoids obstacles by obstacle growing (:mod:`.avoid`): landmarks from
Vision, the Visual Memory and the Map Manager and bumped points from the
Visual Memory become circles, blocked edges rounded rectangles; when the
direction the Navigation system wants would enter a forbidden area within
the look-ahead distance, it bids ``avoid_bid`` (high, but below 1 so an
override such as teleoperation stays possible) to move tangentially to the
grown obstacle, and bids nothing when safe.  A series of bumps along the
line between two landmarks is a linear obstacle: it tells the Navigation
system that edge is blocked.  It bids for the camera to look ahead by
equation (5), ``(dist_since_last_look / max_dist_not_looking)^exp``.
"""
from __future__ import annotations

import math
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import (BlockedEdge, Bid, BumperContact, MapSnapshot, CameraState, Decision, Look, MotionCommand, Move, Obstacles, Odometry,
                              Sightings, TargetStatus)
from services.core.fuzzy import mid
from services.core.landmarks import Landmarks
from services.core.plan import plan
from services.core.walls import bump_walls
from services.core.robot import ROBOT_RADIUS_M, ROBOT_SIDE_M, half_side, label_scales_field
from services.runtime.service import Context, Service

from .avoid import Capsule, Circle, EdgeEvidence, avoid, edge_of_bump, line_distance, linear_obstacles


GROW_M = round(ROBOT_RADIUS_M + 0.1, 2)  # 0.45 m: the footprint at any heading, and 0.1 m for the estimates


class PilotParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    max_speed: float = Field(default=0.4, gt=0, le=2.0, description="top forward speed, m/s")
    max_turn: float = Field(default=1.0, gt=0, le=6.0, description="top turn rate, rad/s")
    k_turn: float = Field(default=1.8, gt=0, description="turn rate per radian of heading error")
    turn_in_place_deg: float = Field(default=35.0, ge=0, le=180, description="turn in place beyond this error")
    max_dist_not_looking: float = Field(default=1.093, gt=0, description="eq. (5), metres")
    exp: float = Field(default=2.357, gt=0, description="eq. (5) exponent")
    look_ahead_tol_deg: float = Field(default=10.0, ge=0, description="a pan within this counts as looking ahead")
    look_ahead_max_tilt_deg: float = Field(default=20.0, ge=0, le=90,
                                           description="looking ahead keeps the head's tilt up to this")
    look_bid_max: float = Field(default=0.9, ge=0, le=1, description="the look-ahead bid is clipped here")
    bid_ttl: float = Field(default=0.5, gt=0, le=10)
    grow: float = Field(default=GROW_M, ge=0, description="landmarks (beyond their box) and walls between them are "
                        "grown by this much: the robot's "
                        "circumscribed radius plus 0.1 m (the paper grows by the robot's diameter, 0.5 m here, "
                        "which shuts gaps of 1.2-1.4 m between two landmarks that the robot passes)")
    bump_grow: float = Field(default=ROBOT_SIDE_M, ge=0, description="bumped points are grown by this much: the "
                             "robot's diameter, as in the paper (a bumped box's extent is unknown)")
    lookahead: float = Field(default=0.45, gt=0, description="check this far along the intended direction, m")
    avoid_bid: float = Field(default=0.95, gt=0, lt=1, description="bid to avoid: above every navigation cap, below 1")
    avoid_speed: float = Field(default=0.6, gt=0, le=1, description="speed fraction while avoiding")
    landmark_fresh_s: float = Field(default=1.0, gt=0, description="forget a landmark location older than this")
    precise_hold_s: float = Field(default=0.3, ge=0, description="a landmark location from a more precise stream "
                                  "(Vision, then the Visual Memory, then the Map Manager) is kept this long "
                                  "against a less precise one")
    label_scales: dict[str, float] = label_scales_field()
    target_bump_margin: float = Field(default=0.35, ge=0, description="a bump this far out of the target's box "
                                      "(beyond its half side) is arriving, not an obstacle, m")
    line_tol: float = Field(default=0.3, gt=0, description="a bump this close to the line between landmarks is on it")
    line_gap: float = Field(default=0.7, gt=0, description="bumps closer than this form a linear obstacle")
    line_min_bumps: int = Field(default=3, ge=2, description="bumps needed for a linear obstacle")
    edge_episodes: int = Field(default=2, ge=1, description="separate bumps on one map edge that block it")
    edge_spread: float = Field(default=0.35, ge=0, description="... spread at least this far along the edge, m")
    edge_memory_s: float = Field(default=120.0, gt=0, description="... within this long")
    pair_max_len: float = Field(default=5.0, ge=0, description="a bump on no map edge is judged against the line "
                                "between any two located landmarks at most this far apart (a wall between two "
                                "landmarks need not be an edge of the map yet: the Map Manager then makes it "
                                "one); 0: map edges only")
    wall_pairs: Literal["edges", "nearest"] = Field(default="edges", description="which landmark pair a wall "
                                                    "of bumps is put between: 'edges', a map edge when one is near "
                                                    "(any pair only when none is); 'nearest', the pair whose line "
                                                    "runs nearest the bumps, a map edge or not, unless a map edge "
                                                    "is within pair_margin of as near (beyond the paper: a wall "
                                                    "between two landmarks that are no edge of the map was put on "
                                                    "an edge from one of its ends that passes near it)")
    pair_margin: float = Field(default=0.1, ge=0, description="... m")
    side_hold_s: float = Field(default=3.0, ge=0, description="keep passing obstacles on one side this long")
    backoff_s: float = Field(default=0.25, ge=0, description="after a bump, back away from it this long (0.5 "
                             "before 25 December; measured in the README's 'Worlds nobody here wrote')")
    backoff_speed: float = Field(default=0.15, ge=0, description="speed of the back-off, m/s")
    plan: bool = Field(default=True, description="beyond the paper: when the intended direction is blocked, move "
                       "along the shortest way round every known grown obstacle (services/core/plan.py) instead of "
                       "the nearer tangent of the first one, and keep to it until the straight way is clear")
    bump_walls: bool = Field(default=False, description="beyond the paper: a row of bumped points off every "
                             "landmark's box and known wall, beside a located landmark (bump_wall_near), is a wall, "
                             "lengthened at both ends up to a located landmark (services/core/walls.py), avoided as "
                             "walls between landmarks are (measured, a mixed result: off, README)")
    bump_wall_min_span: float = Field(default=0.5, ge=0, description="... the row spans at least this, m")
    bump_wall_extend: float = Field(default=2.0, ge=0, description="... and goes on this far beyond it, m")
    bump_wall_near: float | None = Field(default=1.0, ge=0, description="... and passes this near a located "
                                         "landmark's box, the target's not (None: anywhere), m")
    plan_goal_m: float = Field(default=2.0, gt=0, description="the way round leads to this far along the intended "
                               "direction (or to the target, when it is nearer in about that direction), m")
    plan_reach_m: float = Field(default=4.0, gt=0, description="obstacles farther than this are left out, m")
    plan_side_cost: float = Field(default=0.5, ge=0, description="a way round on the other side than the one "
                                  "taken costs this many metres more (no swapping between two ways of one length)")


class Pilot(Service):
    name = "pilot"
    inputs = ("coordinator/decision", "communicator/decision", "base/odom", "base/bumper", "base/camera_state",
              "vision/sightings",
              "visual_memory/sightings", "visual_memory/obstacles", "map_manager/locations",
              "target_tracker/tracking", "map_manager/snapshot")
    outputs = ("cmd_vel", "bid", "blocked_edge")
    period = 0.1
    Params = PilotParams

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self.motion: Decision | None = None
        self.motion_expires = -1.0
        self.dist_since_look = 0.0
        self.tilt = 0.0
        self.bids = 0
        self.nav: Decision | None = None
        self.nav_expires = -1.0
        self.landmarks = Landmarks(dict.fromkeys(("vision", "memory", "map"), "landmark_fresh_s"), params=self.p,
                                   hold_s="precise_hold_s")
        self.points: list[tuple[float, float]] = []
        self.points_changed = False
        self.blocked: set[tuple[int, int]] = set()
        self.exclude: set[int] = set()
        self.map_edges: set[frozenset] | None = None
        self.side = 0
        self.side_until = -1.0
        self.avoiding: str | None = None
        self.avoid_count = 0
        self.planning = False
        self.plans = 0
        self.backoff_until = -1.0
        self.backoff_dir = 0.0
        self.edge_evidence = EdgeEvidence(self.p.edge_episodes, self.p.edge_spread, self.p.edge_memory_s)

    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, Decision) and topic == "communicator/decision":
            if msg.resource == "motion":
                self.nav, self.nav_expires = msg, min(ctx.now, msg.stamp) + msg.ttl
            return
        if isinstance(msg, Sightings):
            self.landmarks.take(ctx.now, topic, msg.sightings)
            return
        if isinstance(msg, Obstacles):
            self.points = [(mid(p.x), mid(p.y)) for p in msg.points]
            self.points_changed = True
            return
        if isinstance(msg, BumperContact):
            # a reflex: a square robot flush against a wall cannot turn in place, so back away first
            self.backoff_until = ctx.now + self.p.backoff_s
            self.backoff_dir = -1.0 if msg.side == "front" else 1.0
            self.bump_on_edge(ctx, msg.x, msg.y)
            return
        if isinstance(msg, MapSnapshot):
            self.map_edges = {frozenset(e) for r in msg.regions for e in ((r[0], r[1]), (r[1], r[2]), (r[0], r[2]))} or None
            return
        if isinstance(msg, TargetStatus):
            t = msg.target
            self.exclude = {t.code} if t is not None and t.kind == "landmark" else set()
            return
        if isinstance(msg, Decision) and msg.resource == "motion":
            old = self.motion.action if self.motion is not None and ctx.now < self.motion_expires else None
            if msg.winner is not None and msg.action is not None:
                self.motion, self.motion_expires = msg, min(ctx.now, msg.stamp) + msg.ttl
            else:
                self.motion, self.motion_expires = None, -1.0
            return msg.action != old  # a new motion: execute it now
        elif isinstance(msg, Odometry):
            self.dist_since_look += math.hypot(mid(msg.dx), mid(msg.dy))
        elif isinstance(msg, CameraState):
            self.tilt = msg.tilt
            if abs(msg.pan) <= math.radians(self.p.look_ahead_tol_deg) and abs(msg.tilt) <= math.radians(self.p.look_ahead_max_tilt_deg):
                self.dist_since_look = 0.0

    def velocity_for(self, action) -> tuple[float, float]:
        """The base velocity that executes a motion action."""
        if action.kind == "stop":
            return 0.0, 0.0
        err = action.direction
        w = max(-self.p.max_turn, min(self.p.max_turn, self.p.k_turn * err))
        if abs(err) > math.radians(self.p.turn_in_place_deg):
            return 0.0, w
        v = self.p.max_speed * action.speed * max(0.0, math.cos(err))
        return v, w

    def look_ahead_bid(self) -> float:
        """Equation (5), clipped below 1 (1 stays free for an override)."""
        return min(self.p.look_bid_max, (self.dist_since_look / self.p.max_dist_not_looking) ** self.p.exp)

    def obstacles(self, now: float) -> list:
        """The grown obstacles (paper Fig. 15)."""
        out: list = []
        view = self.landmarks.view(now)
        for code, lm in view.items():
            if code in self.exclude:
                continue
            x, y = lm.xy
            half = half_side(code, self.p.label_scales)
            out.append(Circle(x, y, self.p.grow + half, f"lm{code}"))
        targets = {c: (*lm.xy, half_side(c, self.p.label_scales))
                   for c in self.exclude if (lm := self.landmarks.latest(c)) is not None}
        for i, (x, y) in enumerate(self.points):
            # a bump on the target's own box is arriving, not an obstacle
            if any(math.hypot(x - tx, y - ty) <= half + self.p.target_bump_margin
                   for tx, ty, half in targets.values()):
                continue
            out.append(Circle(x, y, self.p.bump_grow, f"bump{i}"))
        walls = []
        for a, b in self.blocked:
            la, lb = self.landmarks.best(now, a), self.landmarks.best(now, b)
            if la is not None and lb is not None:
                out.append(Capsule(*la.xy, *lb.xy, self.p.grow, f"edge{a}-{b}"))
                walls.append((*la.xy, *lb.xy))
        if self.p.bump_walls and self.points:
            # a bump on any located landmark's box, the target's included, is on no wall
            lms = {**targets, **{c: (*lm.xy, half_side(c, self.p.label_scales)) for c, lm in view.items()}}
            anchors = {c: v for c, v in lms.items() if c not in self.exclude}
            for i, w in enumerate(bump_walls(self.points, lms, walls, min_span=self.p.bump_wall_min_span,
                                             extend=self.p.bump_wall_extend, anchors=anchors,
                                             near=self.p.bump_wall_near)):
                out.append(Capsule(*w, self.p.grow, f"wall{i}"))
        return out

    def desired_direction(self, now: float) -> float | None:
        """Where the Navigation system wants to go (None: it wants to stand still)."""
        if self.nav is not None and now < self.nav_expires and self.nav.action is not None:
            return self.nav.action.direction if self.nav.action.kind == "move" else None
        if self.motion is not None and now < self.motion_expires and self.motion.action.kind == "move" \
                and self.motion.winner != self.name:
            # an override's motion (teleop, Rescuer via the Coordinator); never the
            # Pilot's own avoidance, which would otherwise keep itself going
            return self.motion.action.direction
        return None

    def fresh_landmarks(self, now: float) -> dict[int, tuple[float, float]]:
        """Egocentric positions of the landmarks located within landmark_fresh_s."""
        return {c: lm.xy for c, lm in self.landmarks.view(now).items()}

    def bump_on_edge(self, ctx: Context, x: float, y: float) -> None:
        """A bump judged against the map's edges when it happens (no odometry
        drift: the bump and the landmarks are both egocentric now); on no
        edge, against the line between any two located landmarks, unless it
        is on a landmark's own box."""
        lms = self.fresh_landmarks(ctx.now)
        hit = edge_of_bump((x, y), lms, self.map_edges, self.p.line_tol) if self.map_edges else None
        nearest = self.p.wall_pairs == "nearest"
        if (hit is None or nearest) and self.p.pair_max_len > 0 and not any(
                math.dist((x, y), xy) <= math.sqrt(2.0) * half_side(c, self.p.label_scales) for c, xy in lms.items()):
            codes = sorted(lms)
            pairs = [frozenset((a, b)) for i, a in enumerate(codes) for b in codes[i + 1:]
                     if math.dist(lms[a], lms[b]) <= self.p.pair_max_len]
            other = edge_of_bump((x, y), lms, pairs, self.p.line_tol)
            # (hit is the nearest map edge: a nearer pair is no map edge)
            if hit is None or (other is not None and line_distance((x, y), lms, other[0]) + self.p.pair_margin
                               < line_distance((x, y), lms, hit[0])):
                hit = other
        if hit is not None and self.edge_evidence.add(hit[0], hit[1], ctx.now):
            self.report_blocked(ctx, *hit[0], how="bumps along the edge")

    def report_blocked(self, ctx: Context, a: int, b: int, how: str) -> None:
        a, b = min(a, b), max(a, b)
        if (a, b) in self.blocked:
            return
        self.blocked.add((a, b))
        ctx.log.info("linear obstacle between landmarks %d and %d (%s)", a, b, how)
        ctx.publish("blocked_edge", BlockedEdge, a=a, b=b)

    def detect_linear_obstacles(self, ctx: Context) -> None:
        if not self.points_changed:
            return
        self.points_changed = False
        lms = self.fresh_landmarks(ctx.now)
        any_pair = self.p.wall_pairs == "nearest" and self.p.pair_max_len > 0
        for a, b in linear_obstacles(self.points, lms, self.p.line_tol, self.p.line_gap, self.p.line_min_bumps,
                                     max_len=self.p.pair_max_len if any_pair else 5.0,
                                     edges=None if any_pair else self.map_edges, min_extent=self.p.edge_spread,
                                     prefer=self.map_edges if any_pair else None, prefer_margin=self.p.pair_margin):
            self.report_blocked(ctx, a, b, how="remembered bumps in a row")

    def on_tick(self, ctx: Context) -> None:
        self.detect_linear_obstacles(ctx)
        desired = self.desired_direction(ctx.now)
        prefer = self.side if ctx.now < self.side_until else 0
        obstacles = [] if desired is None else self.obstacles(ctx.now)
        hit = None if desired is None else avoid(obstacles, desired, self.p.lookahead, prefer)
        way = None
        if desired is not None and self.p.plan and (hit is not None or self.planning):
            way = self.way_round(ctx.now, obstacles, desired, prefer)
            self.planning = way is not None and not way.straight
        else:
            self.planning = False
        if self.planning:  # the way round, counted as avoiding the obstacle first in the way
            hit = (hit[0].key if hit is not None else self.avoiding or "way", way.direction, way.side)
        elif hit is not None:
            hit = (hit[0].key, hit[1], hit[2])
        if hit is not None:
            key, direction, side = hit
            if side:
                self.side, self.side_until = side, ctx.now + self.p.side_hold_s
            if self.avoiding != key:
                self.avoiding = key
                self.avoid_count += 1
            ctx.publish("bid", Bid, bidder=ctx.name, resource="motion",
                        action=Move(direction=direction, speed=self.p.avoid_speed), value=self.p.avoid_bid,
                        ttl=self.p.bid_ttl)
            self.bids += 1
        else:
            self.avoiding = None
        if self.motion is not None and ctx.now < self.motion_expires:
            v, w = self.velocity_for(self.motion.action)
            if ctx.now < self.backoff_until:
                v = self.backoff_dir * self.p.backoff_speed
            ctx.publish("cmd_vel", MotionCommand, v=v, w=w)
        value = self.look_ahead_bid()
        if value > 0.0:
            lim = math.radians(self.p.look_ahead_max_tilt_deg)
            ahead = Look(pan=0.0, tilt=max(-lim, min(lim, self.tilt)))
            ctx.publish("bid", Bid, bidder=ctx.name, resource="camera", action=ahead, value=value,
                        ttl=self.p.bid_ttl)
            self.bids += 1

    def way_round(self, now: float, obstacles: list, desired: float, prefer: int):
        """The shortest way round the known grown obstacles (:func:`.plan.plan`)
        towards ``plan_goal_m`` along ``desired``, or towards the target when
        it is located nearer than that within 30 degrees of it."""
        gx, gy = self.p.plan_goal_m * math.cos(desired), self.p.plan_goal_m * math.sin(desired)
        for c in self.exclude:
            lm = self.landmarks.best(now, c)
            if lm is not None:
                tx, ty = lm.xy
                if math.hypot(tx, ty) < self.p.plan_goal_m and \
                        abs(math.remainder(math.atan2(ty, tx) - desired, math.tau)) < math.radians(30):
                    gx, gy = tx, ty
        circles = [(ob.x, ob.y, ob.r) for ob in obstacles if isinstance(ob, Circle)]
        capsules = [(ob.x1, ob.y1, ob.x2, ob.y2, ob.r) for ob in obstacles if isinstance(ob, Capsule)]
        self.plans += 1
        return plan(circles, capsules, (gx, gy), prefer, self.p.plan_side_cost, self.p.plan_reach_m)

    def status_extra(self) -> dict[str, int]:
        return {"bids": self.bids, "avoidances": self.avoid_count, "plans": self.plans}
