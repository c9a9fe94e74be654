"""Teleoperation: a robot-level bidder that overrides every other system.

The paper keeps the highest bid, 1, free for an override (section 4: the
Pilot's avoidance bids high, but below 1).  ``teleop`` is such a system,
plugged in without touching the others: it is one more bidder of the
Coordinator (whose caps already name it, at 1.0), running as its own
process (``qnav teleop``).  While an operator's command holds it bids
``value`` (1.0) for motion every period (10 Hz), so the Coordinator engages
the Pilot's motion service with the operator's action; on ``release`` it
stops bidding and, within the bid's time-to-live, the other systems steer
again.  If the process dies, its last bid goes stale the same way.

Commands, one per line (case-insensitive)::

    w | forward        move straight ahead
    a | left           turn left  (move towards +turn_deg, in place for the Pilot)
    d | right          turn right (move towards -turn_deg)
    move DEG           move towards DEG degrees, egocentric, left positive, -180..180
    s | stop           hold the robot still
    x | release        stop bidding: the other systems take over
    q | quit           release and end

Lines are fed from another thread (stdin) through :meth:`Teleop.submit`,
which only parses and enqueues; the service applies them on its own thread
in ``on_tick``, so no lock is needed.
"""
from __future__ import annotations

import math
import queue
from typing import Callable

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import Bid, Move, Stop
from services.runtime.service import Context, Service

from .commands import parse


class TeleopParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    value: float = Field(default=1.0, ge=0.0, le=1.0,
                         description="the motion bid while a command holds (1.0: above the Pilot's avoidance)")
    speed: float = Field(default=0.5, ge=0.0, le=1.0, description="speed, a fraction of the Pilot's top speed")
    turn_deg: float = Field(default=90.0, gt=0.0, le=180.0,
                            description="direction of left/right; beyond the Pilot's turn_in_place_deg it turns in place")
    ttl: float = Field(default=0.3, gt=0.0, le=2.0,
                       description="bid time-to-live: how soon the others steer again after release or a crash")


class Teleop(Service):
    name = "teleop"
    inputs = ()
    outputs = ("bid",)
    period = 0.1  # bids at 10 Hz
    Params = TeleopParams

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self.commands: queue.Queue = queue.Queue()
        self.mode: str = "released"  # forward, left, right, move, stop, released
        self.direction = 0.0         # radians, for mode "move"
        self.bids = 0
        self.quit = False
        self.on_quit: Callable[[], None] | None = None  # set by the host process (stop its loop)

    # -------------------------------------------------------- any thread
    @staticmethod
    def parse(line: str) -> tuple[str, float] | None:
        """One command line as ``(mode, degrees)``; None for an empty line; ValueError if not a command."""
        return parse(line)

    def submit(self, line: str) -> tuple[str, float] | None:
        """Parse a line and queue it for the service's thread (safe from any thread)."""
        cmd = self.parse(line)
        if cmd is not None:
            self.commands.put(cmd)
        return cmd

    # -------------------------------------------------------- the service's thread
    def action(self):
        """The motion action the operator holds (None: released)."""
        if self.mode == "released":
            return None
        if self.mode == "stop":
            return Stop()
        deg = {"forward": 0.0, "left": self.p.turn_deg, "right": -self.p.turn_deg}.get(self.mode)
        direction = math.radians(deg) if deg is not None else self.direction
        return Move(direction=max(-math.pi, min(math.pi, direction)), speed=self.p.speed)

    def _apply(self, ctx: Context, mode: str, deg: float) -> None:
        if mode == "quit":
            self.mode, self.quit = "released", True
        elif mode == "release":
            self.mode = "released"
        else:
            self.mode = mode
            self.direction = math.radians(deg)
        ctx.log.info("operator: %s%s", mode, f" {deg:g} deg" if mode == "move" else "")

    def on_tick(self, ctx: Context) -> None:
        while True:
            try:
                mode, deg = self.commands.get_nowait()
            except queue.Empty:
                break
            self._apply(ctx, mode, deg)
            if self.quit:
                break
        act = None if self.quit else self.action()
        if act is not None:
            ctx.publish("bid", Bid, bidder=ctx.name, resource="motion", action=act, value=self.p.value,
                        ttl=self.p.ttl)
            self.bids += 1
        if self.quit and self.on_quit is not None:
            cb, self.on_quit = self.on_quit, None
            cb()

    def status_extra(self) -> dict[str, int]:
        return {"bids": self.bids}
