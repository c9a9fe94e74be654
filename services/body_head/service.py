"""The body-as-head executor: looks executed by turning the base, for a
robot whose camera is fixed (no pan/tilt head: most ROS 2 bases).

The Coordinator engages the camera service with the winning look(pan,
tilt), which a pan/tilt head executes.  A fixed camera cannot; this service
executes the look's pan with the body instead, while the robot stands:

* a look at pan ``b`` becomes an in-place turn towards ``b``;
* a scan (a run of looks from one agent, e.g. the Rescuer's 0, 30, ...,
  150, -30, ..., -150, 0 degrees) becomes an in-place turn through its pans,
  taking frames as it goes.

A look's pan is egocentric when it is made.  The body turns under it, so
the pans of one run of looks by one agent (the camera decision's
``origin``, unchanged) are taken in the frame the body had when the run
began (the scanning agent stands and does not know the body turned): the
bearing to face is ``yaw0 + pan``, with the yaw integrated from odometry.
A run ends when another agent wins the camera, when no look holds it, or
when the robot moves on.

It bids on the motion resource through the Coordinator, like every
robot-level bidder: ``move(direction=remaining turn, speed=0)``, which the
Pilot executes as a turn in place, with the camera decision's value (at most
``bid_max``), so arbitration still decides between standing, moving and
looking: a stop worth more than the look keeps the robot still, the Pilot's
avoidance (0.95) and teleoperation (1.0) win over it.  It bids only while
the robot is to stand (the Navigation system's motion decision, the
Communicator's, is a stop, or there is none: a move ends the run at once,
whatever the look is worth), and nothing once the body faces the look's
bearing within ``tolerance_deg``.
The tilt is not executed (a fixed camera's tilt is its mounting).

It is not a default trial service: a trial starts it when its parameters
name it (``body_head: {}``), and a trial with a ROS 2 robot whose preset
has no head (``head: null``, e.g. the TurtleBot 4) starts it by itself
(:func:`services.launch.registry.trial_services`).  The Coordinator must
accept its bids: the launcher adds ``body_head`` to the Coordinator's caps
at ``bid_max`` unless the parameters give it a cap.
"""
from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import Bid, Decision, Move, Odometry
from services.core.fuzzy import mid, wrap_angle
from services.runtime.service import Context, Service


class BodyHeadParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    tolerance_deg: float = Field(default=6.0, gt=0, le=45, description="a look is done when the body faces its "
                                 "bearing within this")
    bid_max: float = Field(default=0.92, ge=0, le=1, description="its motion bids are the camera decision's value "
                           "clipped here (and its cap at the Coordinator): above Navigation's 0.9, so a stop-and-look "
                           "of equal value turns; below the Pilot's avoidance (0.95) and teleoperation (1.0)")
    bid_ttl: float = Field(default=0.3, gt=0, le=10, description="seconds a turn bid stays valid")


class BodyHead(Service):
    name = "body_head"
    inputs = ("coordinator/decision", "communicator/decision", "base/odom")
    outputs = ("bid",)
    period = 0.1
    Params = BodyHeadParams

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self.yaw = 0.0                   # integrated from odometry (only differences matter)
        self.camera: Decision | None = None
        self.camera_expires = -1.0
        self.motion: Decision | None = None
        self.motion_expires = -1.0
        self.run: tuple[str, float] | None = None   # (origin of the run of looks, yaw when it began)
        self.bids = 0
        self.runs = 0

    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, Odometry):
            self.yaw += mid(msg.dyaw)
        elif isinstance(msg, Decision):
            live = msg.winner is not None and msg.action is not None
            expires = min(ctx.now, msg.stamp) + msg.ttl if live else -1.0
            if topic == "coordinator/decision" and msg.resource == "camera":
                self.camera, self.camera_expires = (msg if live else None), expires
            elif topic == "communicator/decision" and msg.resource == "motion":
                self.motion, self.motion_expires = (msg if live else None), expires

    def standing(self, now: float) -> bool:
        """The Navigation system wants the robot to stand: its motion decision is a stop, or it has none."""
        m = self.motion
        return m is None or now >= self.motion_expires or m.action.kind == "stop"

    def turn_for(self, now: float) -> float | None:
        """The turn (radians, left positive) that executes the camera decision now; None: none to make."""
        cam = self.camera
        if cam is None or now >= self.camera_expires or not self.standing(now):
            self.run = None
            return None
        origin = cam.origin or cam.winner
        if self.run is None or self.run[0] != origin:
            self.run = (origin, self.yaw)
            self.runs += 1
        err = wrap_angle(self.run[1] + cam.action.pan - self.yaw)
        return None if abs(err) <= math.radians(self.p.tolerance_deg) else err

    def on_tick(self, ctx: Context) -> None:
        err = self.turn_for(ctx.now)
        if err is None:
            return
        value = min(self.p.bid_max, self.camera.value or 0.0)
        if value <= 0.0:
            return
        ctx.publish("bid", Bid, bidder=ctx.name, resource="motion", action=Move(direction=err, speed=0.0),
                    value=value, ttl=self.p.bid_ttl)
        self.bids += 1

    def status_extra(self) -> dict[str, int]:
        return {"bids": self.bids, "runs": self.runs}
