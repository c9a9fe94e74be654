"""The Pilot system (paper section 4.1): executive for motion.

It offers the motion service: the Coordinator engages it with the winning
motion action (move(direction), stop), which it turns into velocity
commands for the robot base within its speed limits; when no live decision
holds, it sends nothing and the base's watchdog stops the robot.  It bids
for the camera to look ahead by equation (5),
``(dist_since_last_look / max_dist_not_looking)^exp``.
"""
from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import Bid, CameraState, Decision, Look, MotionCommand, Odometry
from services.runtime.service import Context, Service


class PilotParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    max_speed: float = Field(default=0.4, gt=0, le=2.0, description="top forward speed, m/s")
    max_turn: float = Field(default=1.0, gt=0, le=6.0, description="top turn rate, rad/s")
    k_turn: float = Field(default=1.8, gt=0, description="turn rate per radian of heading error")
    turn_in_place_deg: float = Field(default=35.0, ge=0, le=180, description="turn in place beyond this error")
    max_dist_not_looking: float = Field(default=1.0, gt=0, description="eq. (5), metres")
    exp: float = Field(default=2.0, gt=0, description="eq. (5) exponent")
    look_ahead_tol_deg: float = Field(default=10.0, ge=0, description="a pan within this counts as looking ahead")
    look_ahead_max_tilt_deg: float = Field(default=20.0, ge=0, le=90,
                                           description="looking ahead keeps the head's tilt up to this")
    look_bid_max: float = Field(default=0.9, ge=0, le=1, description="the look-ahead bid is clipped here")
    bid_ttl: float = Field(default=0.5, gt=0, le=10)


class Pilot(Service):
    name = "pilot"
    inputs = ("coordinator/decision", "base/odom", "base/camera_state")
    period = 0.1
    triggers = ("coordinator/decision",)
    Params = PilotParams

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self.motion: Decision | None = None
        self.motion_expires = -1.0
        self.dist_since_look = 0.0
        self.tilt = 0.0
        self.bids = 0

    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, Decision) and msg.resource == "motion":
            if msg.winner is not None and msg.action is not None:
                self.motion, self.motion_expires = msg, ctx.now + msg.ttl
            else:
                self.motion, self.motion_expires = None, -1.0
        elif isinstance(msg, Odometry):
            self.dist_since_look += math.hypot(0.5 * (msg.dx.lo[-1] + msg.dx.hi[-1]), 0.5 * (msg.dy.lo[-1] + msg.dy.hi[-1]))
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

    def on_tick(self, ctx: Context) -> None:
        if self.motion is not None and ctx.now < self.motion_expires:
            v, w = self.velocity_for(self.motion.action)
            ctx.publish("cmd_vel", MotionCommand, v=v, w=w)
        value = self.look_ahead_bid()
        if value > 0.0:
            lim = math.radians(self.p.look_ahead_max_tilt_deg)
            ahead = Look(pan=0.0, tilt=max(-lim, min(lim, self.tilt)))
            ctx.publish("bid", Bid, bidder=ctx.name, resource="camera", action=ahead, value=value,
                        ttl=self.p.bid_ttl)
            self.bids += 1

    def status_extra(self) -> dict[str, int]:
        return {"bids": self.bids}
