"""The Target Tracker (paper section 5.2).

It keeps the target located and moves towards it.  The imprecision of the
target's location is equation (6), ``I = (eps/2pi)^beta``, where ``eps`` is 0
while the target is in the camera's view, the width of the 70% alpha-cut of
its fuzzy heading when the location comes from the Visual Memory or the
Map Manager, and 2*pi (I = 1) when no location has come within a time
limit.  It bids to move towards the target by equation (7),
``kappa1 (1 - I^(1/alpha))``, and to look at it by equation (8),
``kappa2 sin(pi I)``, broadcasts the imprecision, and decides whether the
robot is at the target: the upper bound of the phi-cut of the fuzzy
distance below delta times the robot's size.  For an edge target (a
diverting target between landmarks L_l and L_r) it uses the larger of the
two imprecisions, moves along the bearing between them, looks at the more
imprecise one, and declares the edge crossed when the robot is on the left
of the directed line L_l -> L_r.
"""
from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import Bid, BumperContact, LandmarkTarget, Look, Move, Sightings, Stop, TargetAnnouncement, TargetStatus
from services.core.fuzzy import TWO_PI, Fuzzy, angle_width, mid, wrap_angle
from services.core.landmarks import Landmarks, Sighted
from services.core.robot import ROBOT_SIDE_M, clip_pan, half_side, label_scales_field
from services.runtime.service import Context, Service

from . import equations as eq


class TargetTrackerParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    target: int | None = Field(default=None, ge=0, description="initial target; else wait for the Rescuer's")
    kappa1: float = Field(default=0.7714, ge=0, le=1, description="eq. (7): highest move bid")
    kappa2: float = Field(default=0.2365, ge=0, le=1, description="eq. (8): highest look bid")
    alpha: float = Field(default=4.644, gt=0, description="eq. (7): how fast move bids fall with imprecision")
    beta: float = Field(default=0.5511, gt=0, description="eq. (6): shape of the imprecision function")
    phi: float = Field(default=0.6321, ge=0, le=1, description="alpha-cut level of the at-target test")
    delta: float = Field(default=1.065, gt=0, description="at target when the phi-cut of the distance is below "
                         "delta * robot_size (plus half the target box's side: distances are to box centres)")
    label_scales: dict[str, float] = label_scales_field()
    robot_size: float = Field(default=ROBOT_SIDE_M, gt=0, description="body size of the robot, m")
    in_view_s: float = Field(default=0.25, gt=0, description="a Vision sighting this recent means 'in view'")
    location_timeout_s: float = Field(default=1.5, gt=0, description="no location for this long: I = 1")
    slow_distance: float = Field(default=2.0, gt=0, description="slow down within this distance of the target")
    min_speed: float = Field(default=0.25, gt=0, le=1, description="speed fraction near the target")
    approach_look_max: float = Field(default=0.65, ge=0, le=1, description="beyond the paper: the approach look "
                                     "bid within slow_distance of the target: above the Risk Manager's random looks "
                                     "(gamma_r), so the camera keeps the target framed on the last metres, where "
                                     "arriving is decided")
    touch_arrival: bool = Field(default=True, description="beyond the paper: a front bump on the target's box is "
                                "arriving (touching it, the robot's centre is within its half diagonal of the box)")
    touch_tolerance: float = Field(default=0.2, ge=0, description="a bump is on the target's box when the contact "
                                   "point is within the box's half diagonal plus this of the estimated centre, m")
    touch_window_s: float = Field(default=0.3, gt=0, description="a bump this recent counts for touch arrival, s")
    eps_alpha: float = Field(default=0.7, ge=0, le=1, description="eq. (6): out of view, eps is the width of "
                             "this alpha-cut of the target's heading")
    tilt_min_distance: float = Field(default=0.3, gt=0, description="the tilt to look at a landmark is computed "
                                     "for no less than this distance, m")
    look_max_tilt: float = Field(default=1.5, gt=0, le=math.pi / 2, description="a look bid's tilt is clipped "
                                 "to +-this, rad")
    bid_ttl: float = Field(default=0.5, gt=0, le=10, description="time-to-live of each bid, s")


class TargetTracker(Service):
    name = "target_tracker"
    inputs = ("vision/sightings", "visual_memory/sightings", "map_manager/locations", "rescuer/target", "base/bumper")
    outputs = ("tracking", "nav_bid")
    period = 0.1
    Params = TargetTrackerParams

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self.target = LandmarkTarget(code=self.p.target) if self.p.target is not None else None
        self.landmarks = Landmarks({"vision": "in_view_s", "memory": "location_timeout_s", "map": "location_timeout_s"},
                                   params=self.p)
        self.imprecision = 1.0
        self.at_target = False
        self.bids = 0
        self.label_heights: dict[int, float] = {}  # code -> label centre over the camera, m
        self.contact: tuple[float, float, float] | None = None  # (time, x, y) of the latest front bump, egocentric
        self.touches = 0

    # ------------------------------------------------------------ inputs
    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, BumperContact):
            if msg.side == "front":
                self.contact = (ctx.now, msg.x, msg.y)
            return None
        if isinstance(msg, TargetAnnouncement):
            if msg.target != self.target:
                self.target = msg.target
                self.at_target = False
            return
        if isinstance(msg, Sightings):
            source = self.landmarks.take(ctx.now, topic, msg.sightings)
            if source == "vision":
                for s in msg.sightings:
                    if s.elevation is not None:
                        # the label's height over the camera is the landmark's own: it
                        # gives the tilt to look at it from anywhere later
                        self.label_heights[s.code] = mid(s.distance) * math.tan(s.elevation)
            tgt = self.target
            codes = () if tgt is None else (tgt.code,) if tgt.kind == "landmark" else (tgt.left, tgt.right)
            # the camera sees the target: bid on what it saw at once
            return source == "vision" and any(s.code in codes for s in msg.sightings)

    def locate(self, now: float, code: int) -> tuple[Sighted | None, float]:
        """Best current location of a landmark and its eps_theta (eq. 6).

        In the camera's view (a Vision sighting within ``in_view_s``): eps =
        0.  Otherwise the least imprecise (eq. 3) of the Visual Memory's and
        the Map Manager's fresh estimates, with eps the width of the
        ``eps_alpha`` cut of its heading."""
        loc = self.landmarks.best(now, code)
        if loc is None:
            return None, TWO_PI
        if loc.stream == "vision":
            return loc, 0.0
        return loc, angle_width(loc.heading, self.p.eps_alpha)

    def distance_bound(self, now: float, code: int) -> float:
        """The upper bound of the phi-cut of the distance to a landmark.  Every
        fresh estimate (seen, remembered, computed) is an outer bound of the
        truth, so the tightest of their upper bounds is one too."""
        best = math.inf
        for loc in self.landmarks.fresh(now, code):
            best = min(best, loc.distance.cut(self.p.phi)[1])
        return best

    def touching(self, now: float, code: int, loc: Sighted) -> bool:
        """Beyond the paper: is the latest front bump on the target's own box?
        The camera cannot frame a label on the last half metre (a double-size
        label fills the 45-degree view at 0.72 m), so the estimate there is the
        Visual Memory's, widened by odometry; a bump whose contact point lies on
        the box as estimated settles it (the referee's 0.6 m is then met with
        room to spare: touching, the robot's centre is within its half
        diagonal, 0.35 m, of the box)."""
        if not self.p.touch_arrival or self.contact is None or now - self.contact[0] > self.p.touch_window_s:
            return False
        d, h = loc.distance.mid, loc.heading.mid
        cx, cy = d * math.cos(h), d * math.sin(h)
        reach = math.sqrt(2.0) * half_side(code, self.p.label_scales) + self.p.touch_tolerance
        return math.hypot(self.contact[1] - cx, self.contact[2] - cy) <= reach

    def arrival_distance(self, code: int) -> float:
        """delta times the robot's size from the box's surface, as a distance to its centre."""
        return self.p.delta * self.p.robot_size + half_side(code, self.p.label_scales)

    def imprecision_of(self, eps: float) -> float:
        """Equation (6)."""
        return eq.imprecision_of(eps, self.p.beta)

    # ------------------------------------------------------------ bidding
    def move_bid(self, imp: float) -> float:
        """Equation (7)."""
        return eq.move_bid(imp, self.p.kappa1, self.p.alpha)

    def look_bid(self, imp: float) -> float:
        """Equation (8)."""
        return eq.look_bid(imp, self.p.kappa2)

    def tilt_for(self, code: int, loc: Sighted) -> float | None:
        """The tilt to look at a landmark: its sighting's elevation, else from
        the label height Vision measured before and the current distance;
        None when neither was measured."""
        if loc.elevation is not None:
            return loc.elevation
        h = self.label_heights.get(code)
        if h is None:
            return None
        return math.atan2(h, max(self.p.tilt_min_distance, loc.distance.mid))

    def approach_look_bid(self, distance: Fuzzy) -> float:
        """Beyond the paper (see :func:`.equations.approach_look_bid`)."""
        return eq.approach_look_bid(distance, self.p.approach_look_max, self.p.slow_distance)

    def on_tick(self, ctx: Context) -> None:
        tgt = self.target
        heading = None
        distance = None
        look_at = None
        tilt = 0.0
        tilt_known = None  # the tilt for the target's label, when its elevation or height was measured
        if tgt is None:
            imp = 1.0
        elif tgt.kind == "landmark":
            loc, eps = self.locate(ctx.now, tgt.code)
            imp = self.imprecision_of(eps)
            if loc is not None:
                heading = wrap_angle(loc.heading.mid)
                distance = loc.distance
                look_at = heading
                tilt_known = self.tilt_for(tgt.code, loc)
                tilt = 0.0 if tilt_known is None else tilt_known
                self.at_target = self.distance_bound(ctx.now, tgt.code) < self.arrival_distance(tgt.code)
                if not self.at_target and self.touching(ctx.now, tgt.code, loc):
                    self.at_target = True
                    self.touches += 1
        else:  # edge target: cross between left and right
            (ll, el), (lr, er) = self.locate(ctx.now, tgt.left), self.locate(ctx.now, tgt.right)
            il, ir = self.imprecision_of(el), self.imprecision_of(er)
            imp = max(il, ir)
            if ll is not None and lr is not None:
                heading, self.at_target = eq.edge_crossing(ll.distance, ll.heading, lr.distance, lr.heading)
                look_at = wrap_angle((ll if il >= ir else lr).heading.mid)
            else:
                missing = ll if ll is not None else lr
                look_at = wrap_angle(missing.heading.mid) if missing is not None else None
        self.imprecision = imp
        ctx.publish("tracking", TargetStatus, target=tgt, imprecision=imp, heading=heading,
                    distance=distance.to_msg() if distance is not None else None,
                    at_target=self.at_target and tgt is not None,
                    tilt=tilt_known)
        if tgt is None:
            return
        if self.at_target:  # arrived, or the edge is crossed: no more moving towards it
            self._bid(ctx, "motion", Stop(), self.p.kappa1)
        elif heading is not None:
            speed = 1.0
            if distance is not None:
                speed = min(1.0, max(self.p.min_speed, distance.mid / self.p.slow_distance))
            self._bid(ctx, "motion", Move(direction=heading, speed=speed), self.move_bid(imp))
        if look_at is not None:
            pan = clip_pan(look_at)
            value = self.look_bid(imp)
            if tgt.kind == "landmark" and distance is not None and not self.at_target:
                value = max(value, self.approach_look_bid(distance))
            lim = self.p.look_max_tilt
            self._bid(ctx, "camera", Look(pan=pan, tilt=max(-lim, min(lim, tilt))), value)

    def _bid(self, ctx: Context, resource: str, action, value: float) -> None:
        value = min(1.0, max(0.0, value))
        if value <= 0.0:
            return
        ctx.publish("nav_bid", Bid, bidder=ctx.name, resource=resource, action=action, value=value, ttl=self.p.bid_ttl)
        self.bids += 1

    def status_extra(self) -> dict[str, int]:
        return {"bids": self.bids, "touch_arrivals": self.touches}
