"""The Rescuer (paper section 5.4): gets the robot out of trouble.

* At the start it stops the robot and scans around, then announces the target.
* When the path is blocked it asks the Map Manager for a diverting target
  and announces it.  Blocked means the Pilot reports a linear obstacle, or
  the Pilot's avoidance has held the motion for most of the last
  ``blocked_window_s``: an obstacle it cannot easily get round, whether or
  not it lies between two located landmarks.  A diverting
  target that is only a direction is handled with the paper's device: the
  Rescuer turns the robot that way and keeps it moving there for a while,
  announcing a landmark that does not exist, so that the Target Tracker,
  finding no location for it, raises the imprecision to 1 and wakes the
  Rescuer up again, by which time new landmarks may have been seen.
* When no diverting target can be computed it turns the robot around by a
  random angle in pi +- pi/6 and moves that way for a while.
* When the imprecision of the target's location passes a threshold it
  stops and scans, and if the scan does not bring it down, asks for a
  diverting target.
* When a diverting target is reached, it announces the original target again.
* Beyond the paper: a request says which landmarks not to send the robot to
  (``MapRequest.skip``: reached lately without finding the target there), so a target hidden behind a landmark does not bring the
  robot back to it forever; and a direction answered while the robot
  already follows one about that way (``same_direction_deg``) continues it
  rather than counting as a new diverting target.  A direction the map reverses
  (``reverse_deg``) within ``commit_s`` of taking it is kept, unless the
  robot was blocked that way: two ways round of about the same length
  otherwise swap as the robot moves and sees, and it goes back and forth.
* Beyond the paper: a landmark target lost closer than its label can be
  framed from (:func:`~services.core.robot.frame_distance`: a double-size
  label's bars and code fill the 45-degree view at about a metre) is not
  scanned for from there, where no look can read it: the robot turns away,
  backs off to that distance, turns back towards where it believes the
  landmark is, and scans from there, looking that way first (``reframe``).
* Beyond the paper: a progress check (``progress_time_s``, as Nav2's
  progress checker): a robot meant to move (navigating, or along a
  direction) that stays within ``progress_radius_m`` of one point that long
  gives the way up (remembered as failed) and turns around (5.4).  A map
  that keeps answering the same direction into a corner no longer holds
  the robot there: the same direction continues a diverting target, so
  neither a new one nor the blocked window would end it.
* Beyond the paper, once linear obstacles are known: a diverting target
  reached asks for the next one on the route (``continuing``), saying which
  edge was just crossed (``MapRequest.crossed``: near it the map puts the
  robot beyond it, whatever its estimate says) and asking for a
  ``shortcut`` (the goal itself when the straight way to it crosses no known
  wall: the paper's "back to the target" wherever that is safe).

Its bids are constant, omega, above every other navigation agent's maximum.

It is a state machine (:mod:`.states`): :class:`~.states.State` names the
states, :meth:`Rescuer.transition` is the one way between them, and each
tick runs the current state's behaviour from :attr:`Rescuer.BEHAVIOUR`.
"""
from __future__ import annotations

import math
from typing import Callable, ClassVar

from pydantic import BaseModel, ConfigDict, Field

from schemas.messages import (MAX_LANDMARKS, BlockedEdge, Bid, Decision, EdgeTarget, LandmarkTarget, Look, MapReply, MapRequest, Move,
                              Odometry, Stop, TargetAnnouncement, TargetStatus)
from services.core.fuzzy import mid, wrap_atan2
from services.core.robot import frame_distance, label_scale, label_scales_field
from services.runtime.service import Context, Service

from .states import NONEXISTENT, ScanReason, State, as_target, first_looks, pilot_share, scan_positions


class RescuerParams(BaseModel):
    model_config = ConfigDict(extra="forbid", validate_assignment=True)
    target: int | None = Field(default=None, ge=1, description="the target to reach (the user's)")
    omega: float = Field(default=0.8365, gt=0, le=1, description="constant bid, above kappa1, kappa2 and gamma_r")
    imprecision_threshold: float = Field(default=0.5905, gt=0, le=1, description="I-bar: stop and scan above this")
    imprecision_ok: float = Field(default=0.25, ge=0, le=1, description="a scan ends early below this")
    lost_hold_s: float = Field(default=1.0, ge=0, description="imprecision must stay high this long")
    lost_scans: int = Field(default=2, ge=1, description="a target lost again after this many scans for it within "
                            "lost_window_s is given up on (a new diverting target), not scanned for again")
    lost_window_s: float = Field(default=40.0, ge=0, description="... the window of those scans")
    scan_pans_deg: tuple[float, ...] = Field(default=(0, 30, 60, 90, 120, 150, -30, -60, -90, -120, -150, 0),
                                             description="the camera pans of a scan (30 degrees apart: the field "
                                             "of view is 45)")
    scan_tilt_deg: float = Field(default=0.0, ge=-90, le=90, description="the tilt of a scan: level sees labels "
                                 "from 0.6 m out (looking up cuts off a near label's bottom)")
    lost_scan_tilts_deg: tuple[float, ...] = Field(default=(0.0, 25.0), description="a scan for a lost target "
                                                   "repeats the pans at each of these tilts (raised labels, close)")
    lost_first_tilts_deg: tuple[float, ...] = Field(default=(0.0, 25.0, 50.0), description="beyond the paper: a "
                                                    "scan for a lost landmark whose heading is still estimated first "
                                                    "looks that way at each of these tilts (a label up to 1.2 m high "
                                                    "seen from under a metre needs 50), then scans as before; () "
                                                    "scans only")
    scan_dwell_s: float = Field(default=0.6, gt=0, description="time at each scan position")
    direction_time_s: float = Field(default=3.0, gt=0, description="how long to move along a direction target")
    search_growth: float = Field(default=1.5, ge=1.0, description="beyond the paper: each turn-around after one "
                                 "with no diverting target found between moves this many times longer than the one "
                                 "before (a search that widens, not one that swings about where it started; 1: the "
                                 "paper's)")
    search_max_s: float = Field(default=12.0, gt=0, description="... up to this long")
    search_turn_deg: float = Field(default=90.0, gt=0, le=180, description="beyond the paper: a turn-around after "
                                   "one with no diverting target found between turns by this much (always the same "
                                   "way) instead of 180, so that with search_growth the search is a spiral that "
                                   "covers the floor round where it started rather than a line through it (a target "
                                   "hidden from the start behind boxes is found); 180: the paper's")
    turn_tolerance_deg: float = Field(default=10.0, gt=0, description="a turn is done within this of its heading")
    turn_timeout_s: float = Field(default=8.0, gt=0, description="... or after this long")
    turn_speed: float = Field(default=0.5, gt=0, le=1, description="speed fraction of a turn")
    turn_around_spread_deg: float = Field(default=30.0, ge=0, le=180, description="turning around is by 180 "
                                          "degrees plus a random angle within +-this (5.4: pi +- pi/6)")
    direction_speed: float = Field(default=0.8, gt=0, le=1, description="speed fraction along a direction target")
    same_direction_deg: float = Field(default=45.0, ge=0, le=180, description="a direction answered while one is "
                                      "followed, within this of it, continues it (not a new diverting target)")
    reverse_deg: float = Field(default=120.0, ge=0, le=180, description="a direction answered while one is followed, "
                               "this far from it or more, is a reversal ...")
    commit_s: float = Field(default=20.0, ge=0, description="... kept out for this long after the followed direction "
                            "was taken, unless the robot was blocked that way (0: never)")
    reply_timeout_s: float = Field(default=1.0, gt=0, description="no answer from the Map Manager this long: "
                                   "as if it had none")
    announce_period_s: float = Field(default=1.0, gt=0, description="the target is announced again this often, "
                                     "for agents that (re)join")
    blocked_window_s: float = Field(default=15.0, gt=0, description="judge 'blocked' over this long")
    blocked_window_wall_s: float | None = Field(default=None, gt=0, description="once the Pilot has reported a wall "
                                                "(a blocked edge), judge 'blocked' over this long instead: the way "
                                                "round a wall is longer than the way round a box (None: "
                                                "blocked_window_s)")
    blocked_fraction: float = Field(default=0.85, gt=0, le=1,
                                    description="blocked when the Pilot won this share of the window's motion")
    blocked_fill_s: float = Field(default=1.0, ge=0, description="the window counts once the motion decisions "
                                  "held cover it to within this")
    failed_memory_s: float = Field(default=60.0, ge=0, description="a diverting target given up on is not taken "
                                   "again for this long: turn around instead")
    reask_failed: bool = Field(default=False, description="beyond the paper: when the map answers a diverting "
                               "target given up on lately, ask once more without the landmarks given up on "
                               "(MapRequest.skip), and turn around only if that has none")
    reframe: bool = Field(default=True, description="beyond the paper: a landmark target lost closer than its "
                          "label can be framed from is backed off from before the scan (see the module doc)")
    reframe_margin_deg: float = Field(default=8.0, ge=0, lt=22.5, description="... the pointing error a look at "
                                      "the believed heading must allow: the frame distance is for a view this "
                                      "narrower than the camera's")
    reframe_slack_m: float = Field(default=0.25, ge=0, description="... backing off to this beyond the frame "
                                   "distance, m")
    reframe_timeout_s: float = Field(default=12.0, gt=0, description="... each of its turn, move and turn back "
                                     "ends after this long")
    progress_time_s: float = Field(default=20.0, ge=0, description="beyond the paper: a robot meant to move (navigating, "
                                   "or along a direction) that has stayed within progress_radius_m of one point this "
                                   "long makes no progress: the way it follows is given up on and it turns around "
                                   "(5.4), as Nav2's progress checker fails a goal (0: off)")
    progress_radius_m: float = Field(default=0.5, gt=0, description="... moving less than this from where it was, m")
    label_scales: dict[str, float] = label_scales_field()
    bid_ttl: float = Field(default=0.5, gt=0, le=10, description="time-to-live of each bid, s")


class Rescuer(Service):
    name = "rescuer"
    inputs = ("target_tracker/tracking", "pilot/blocked_edge", "map_manager/reply", "base/odom",
              "coordinator/decision")
    outputs = ("target", "map_request", "nav_bid")
    period = 0.1
    Params = RescuerParams

    def __init__(self, params=None) -> None:
        super().__init__(params)
        self.goal = self.p.target
        self.current = None  # the announced target
        self.diverting = 0
        self.state = State.IDLE if self.goal is None else State.SCAN
        self.state_t = 0.0  # when the current state was entered
        self.scan_reason = ScanReason.INITIAL
        self.scan_first: list[tuple[float, float]] = []
        self.yaw = 0.0  # heading integrated from odometry (for turns and direction targets)
        self.x = self.y = 0.0  # position integrated from odometry (for backing off to reframe a label)
        self.reframe_xy: tuple[float, float] = (0.0, 0.0)  # where the lost landmark is believed to be
        self.reframe_d = 0.0  # the distance from it to back off to
        self.reframe_phase = ""  # "away", "back", "face"
        self.reframes = 0
        self.reframed = False  # backed off since the target was last found
        self.turn_goal = 0.0
        self.direction_goal = 0.0
        self.status: TargetStatus | None = None
        self.high_since: float | None = None
        self.req_id = 0
        self.pending: int | None = None
        self.pending_t = 0.0
        self.reached = False
        self.bids = 0
        self.next_announce = 0.0
        self.started = False
        self.motion_wins: list[tuple[float, bool]] = []  # (time, won by the Pilot)
        self.failed: dict = {}  # diverting target -> when it was given up on
        self.goal_fails: list[float] = []  # when heading straight for the goal failed
        self.scanned_for_block = False
        self.failed_edges: dict[frozenset, float] = {}  # edges not crossed (or avoided by the map) -> when
        self.blocked_seen: set[frozenset] = set()  # linear obstacles the Pilot reported
        self.continuing = False  # the pending request follows the route after a diverting target
        self.direction_since = -math.inf  # when the direction followed was taken as a diverting target
        self.ask_blocked = False  # the pending request was made because the way ahead was blocked
        self.visited: dict[int, float] = {}  # landmarks reached as diverting targets -> when
        self.lost_scan_times: list[float] = []  # scans for the current target, lost (reset when it changes)
        self.turnarounds = 0  # turn-arounds in a row with no diverting target between
        self.direction_s = self.p.direction_time_s  # how long the DIRECTION state moves
        self.reasking = False  # the pending request asks again, without the landmarks given up on
        self.progress_ref: tuple[float, float, float] | None = None  # (t, x, y): where the robot was, moving
        self.no_progress = 0  # times the progress check gave the way up

    # ------------------------------------------------------------ inputs
    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if isinstance(msg, Odometry):
            dx, dy, c, s = mid(msg.dx), mid(msg.dy), math.cos(self.yaw), math.sin(self.yaw)
            self.x, self.y = self.x + c * dx - s * dy, self.y + s * dx + c * dy  # the step is in the frame before it
            self.yaw = wrap_atan2(self.yaw + mid(msg.dyaw))
        elif isinstance(msg, TargetStatus):
            self.status = msg
            if self.state is State.SCAN and self.scan_reason is ScanReason.INITIAL and self.current is None \
                    and msg.target is not None and self.goal is not None:
                # a Rescuer (re)started in a running system: the robot is already under
                # way to this target (the goal or a diverting one): carry on, no scan
                ctx.log.info("joining a run under way to %s", msg.target)
                self.current = msg.target
                self.transition(ctx, State.NAVIGATE)
        elif isinstance(msg, BlockedEdge):
            self.blocked_seen.add(frozenset((msg.a, msg.b)))
            if self.state is State.NAVIGATE and not self.reached:
                ctx.log.info("path blocked between %d and %d: asking for a diverting target", msg.a, msg.b)
                self.ask(ctx, failed=False, blocked=True)
        elif isinstance(msg, Decision) and msg.resource == "motion" and msg.winner is not None:
            self.motion_wins.append((ctx.now, msg.winner == "pilot"))
            start = ctx.now - self.blocked_window() - self.p.blocked_fill_s
            while self.motion_wins and self.motion_wins[0][0] < start:
                self.motion_wins.pop(0)
        elif isinstance(msg, MapReply) and msg.requester == ctx.name and msg.request_id == self.pending:
            self.pending = None
            self.on_diverting(ctx, msg.diverting)

    # ------------------------------------------------------------ actions
    def announce(self, ctx: Context, target) -> None:
        if target != self.current:
            self.lost_scan_times = []
        self.current = target
        ctx.publish("target", TargetAnnouncement, target=target, goal=self.goal, diverting=self.diverting)
        self.next_announce = ctx.now + self.p.announce_period_s

    def give_up(self, ctx: Context) -> None:
        """The current diverting target did not work (blocked, or lost after a scan)."""
        self.failed = {t: when for t, when in self.failed.items() if ctx.now - when <= self.p.failed_memory_s}
        if self.current is not None and self.current != LandmarkTarget(code=self.goal):
            self.failed[self.current] = ctx.now
        elif self.current is not None:
            self.goal_fails.append(ctx.now)
        if isinstance(self.current, EdgeTarget):
            self.failed_edges[frozenset((self.current.left, self.current.right))] = ctx.now

    def avoid_edges(self, now: float) -> tuple[tuple[int, int], ...]:
        self.failed_edges = {e: t for e, t in self.failed_edges.items() if now - t <= self.p.failed_memory_s}
        return tuple(sorted(tuple(sorted(e)) for e in self.failed_edges))[:64]

    def skip_landmarks(self, now: float) -> tuple[int, ...]:
        """Landmarks the Map Manager should not send the robot to: reached
        lately (looked from), within ``failed_memory_s``.  (Skipping the ones
        given up on too cost class4_walls_b start 0 its arrival: a target
        given up on is still turned away from, 5.4, when it comes back.)"""
        self.visited = {c: t for c, t in self.visited.items() if now - t <= self.p.failed_memory_s}
        return tuple(sorted(set(self.visited) - {NONEXISTENT, self.goal}))[:MAX_LANDMARKS]

    def ask(self, ctx: Context, failed: bool = True, continuing: bool = False, blocked: bool = False,
            reask: bool = False) -> None:
        """Ask for a diverting target; ``failed``: the current one did not work;
        ``continuing``: one was reached and this asks for the next on the route
        (an edge reached is an edge crossed: the request says which, so the
        map puts the robot beyond it); ``blocked``: the way ahead is blocked
        (a direction may then reverse)."""
        toward = None
        crossed = ((self.current.left, self.current.right)
                   if continuing and isinstance(self.current, EdgeTarget) else None)
        if failed:
            self.give_up(ctx)
            st = self.status
            if (isinstance(self.current, LandmarkTarget) and self.current.code != NONEXISTENT and st is not None
                    and st.target == self.current and st.heading is not None):
                toward = wrap_atan2(st.heading)  # could not make progress that way: not across that edge
        self.continuing = continuing
        self.ask_blocked = blocked
        self.reasking = reask
        skip = self.skip_landmarks(ctx.now)
        if reask:
            given_up = {t.code for t, when in self.failed.items()
                        if isinstance(t, LandmarkTarget) and ctx.now - when <= self.p.failed_memory_s}
            skip = tuple(sorted((set(skip) | given_up) - {NONEXISTENT, self.goal}))[:MAX_LANDMARKS]
        self.req_id += 1
        self.pending = self.req_id
        self.pending_t = ctx.now
        self.transition(ctx, State.ASKING)
        ctx.publish("map_request", MapRequest, request_id=self.req_id, kind="diverting_target", target=self.goal,
                    avoid=self.avoid_edges(ctx.now), toward=toward, skip=skip,
                    crossed=crossed, shortcut=continuing, blocked=blocked)

    def on_diverting(self, ctx: Context, dt) -> None:
        continuing, self.continuing = self.continuing, False
        reasked, self.reasking = self.reasking, False
        self.direction_s = self.p.direction_time_s
        if dt is not None and dt.kind != "none":
            self.turnarounds = 0  # the map has somewhere to go: the search starts again small
        for a, b in (dt.avoided if dt is not None else ()):
            self.failed_edges.setdefault(frozenset((a, b)), ctx.now)
        if dt is not None and dt.kind == "landmark" and dt.code == self.goal:
            self.goal_fails = [t for t in self.goal_fails if ctx.now - t <= self.p.failed_memory_s]
            if not continuing and len(self.goal_fails) >= 2:
                # the map says "go straight" but that failed again: the map is
                # missing what blocks the way.  Scan for the landmarks at the
                # obstacle's ends; if the map still says "straight", look at
                # the world from elsewhere (turn around, 5.4)
                if not self.scanned_for_block:
                    ctx.log.info("the goal is in the robot's region but the way there failed %d times: scanning",
                                 len(self.goal_fails))
                    self.scanned_for_block = True
                    self.transition(ctx, State.SCAN, ScanReason.BLOCKED)
                    return
                ctx.log.info("the goal is in the robot's region but the way there failed %d times: turning around",
                             len(self.goal_fails))
                self.goal_fails.clear()
                self.scanned_for_block = False
                self.turn_around(ctx)
                return
            ctx.log.info("the goal is in the robot's region: heading for %d", self.goal)
            self.head_for_goal(ctx)
            return
        target = as_target(dt)
        if continuing and target is not None and target == self.current:
            ctx.log.info("the next diverting target is the one just reached: heading for %d", self.goal)
            self.head_for_goal(ctx)
            return
        if continuing and (dt is None or dt.kind == "none"):
            ctx.log.info("no next diverting target (%s): heading for %d", dt.reason if dt else "no answer", self.goal)
            self.head_for_goal(ctx)
            return
        if dt is None or dt.kind == "none":
            ctx.log.info("no diverting target (%s): turning around", dt.reason if dt else "no answer")
            self.turn_around(ctx)
            return
        if dt.kind == "direction" and self.current == LandmarkTarget(code=NONEXISTENT):
            heading = wrap_atan2(self.yaw + dt.heading)
            turn = abs(wrap_atan2(heading - self.direction_goal))
            if turn <= math.radians(self.p.same_direction_deg):
                # the way the robot is already going: keep going, it is the same diverting target
                self.direction_goal = heading
                self.transition(ctx, State.DIRECTION)
                return
            if (turn >= math.radians(self.p.reverse_deg) and not self.ask_blocked
                    and ctx.now - self.direction_since <= self.p.commit_s):
                # the map now prefers the other way round: two ways of about the
                # same length swap as the robot moves and sees.  Keep to the one
                # taken (as a Bug algorithm keeps its side) until it is blocked
                ctx.log.info("the map reverses the direction followed (%.0f deg): keeping it", math.degrees(turn))
                self.transition(ctx, State.DIRECTION)
                return
        t_failed = self.failed.get(target) if target is not None else None
        if t_failed is not None and ctx.now - t_failed <= self.p.failed_memory_s:
            if self.p.reask_failed and not reasked and isinstance(target, LandmarkTarget):
                ctx.log.info("diverting target %s failed %.0f s ago: asking without it", target, ctx.now - t_failed)
                self.ask(ctx, failed=False, blocked=self.ask_blocked, reask=True)
                return
            ctx.log.info("diverting target %s failed %.0f s ago: turning around instead", target, ctx.now - t_failed)
            self.turn_around(ctx)
            return
        self.diverting += 1
        self.progress_ref = None  # a new way: its progress is measured from here
        ctx.log.info("diverting target %d: %s", self.diverting, dt.model_dump(exclude_none=True, exclude={"reason"}))
        if target is not None:
            self.announce(ctx, target)
            self.transition(ctx, State.NAVIGATE)
        else:  # a direction: move that way, chasing a landmark that does not exist
            self.direction_goal = wrap_atan2(self.yaw + dt.heading)
            self.direction_since = ctx.now
            self.announce(ctx, LandmarkTarget(code=NONEXISTENT))
            self.transition(ctx, State.DIRECTION)

    def turn_around(self, ctx: Context) -> None:
        """Section 5.4: turn by a random angle in pi +- pi/6, then move that
        way.  Beyond the paper, when no diverting target was found since the
        last turn-around: turn by ``search_turn_deg`` (+- the same spread) and
        move ``search_growth`` times longer than the last time (a spiral)."""
        self.direction_s = min(self.p.search_max_s, self.p.direction_time_s * self.p.search_growth ** self.turnarounds)
        turn = math.pi if self.turnarounds == 0 else math.radians(self.p.search_turn_deg)
        self.turnarounds += 1
        spread = math.radians(self.p.turn_around_spread_deg)
        self.turn_goal = wrap_atan2(self.yaw + turn + float(ctx.rng.uniform(-spread, spread)))
        self.transition(ctx, State.TURN)

    def head_for_goal(self, ctx: Context) -> None:
        self.progress_ref = None  # a new way: its progress is measured from here
        self.announce(ctx, LandmarkTarget(code=self.goal))
        self.transition(ctx, State.NAVIGATE)

    # ------------------------------------------------------------ the state machine
    @property
    def state(self) -> State:
        return self._state

    @state.setter
    def state(self, value: State | str) -> None:
        self._state = State(value)

    def transition(self, ctx: Context, state: State, scan: ScanReason | None = None) -> None:
        """The one way from a state to another: ``scan`` says why a SCAN is entered."""
        if (state is State.SCAN) != (scan is not None):
            raise ValueError(f"a scan, and only a scan, has a reason: {state}, {scan}")
        self.state, self.state_t = state, ctx.now
        if state not in (State.NAVIGATE, State.DIRECTION, State.ASKING):
            self.progress_ref = None  # stopping on purpose (a scan, a turn): not a lack of progress
        if state is State.NAVIGATE:
            self.reframed = False
        if scan is not None:
            self.scan_reason = scan
            self.scan_first = []

    def bid(self, ctx: Context, resource: str, action) -> None:
        ctx.publish("nav_bid", Bid, bidder=ctx.name, resource=resource, action=action, value=self.p.omega,
                    ttl=self.p.bid_ttl)
        self.bids += 1

    # ------------------------------------------------------------ behaviour
    def on_tick(self, ctx: Context) -> None:
        if not self.started:
            self.started = True
            self.state_t = ctx.now
        if self.goal is None:
            return
        if self.current is not None and ctx.now >= self.next_announce:
            self.announce(ctx, self.current)  # again, for agents that (re)joined
        st = self.status
        on_current = st is not None and self.current is not None and st.target == self.current
        if self.state is State.NAVIGATE and on_current and st.at_target:
            if self.current == LandmarkTarget(code=self.goal):
                self.reached = True
                self.transition(ctx, State.DONE)
                return
            if isinstance(self.current, LandmarkTarget):
                self.visited[self.current.code] = ctx.now  # looked from there: not again while the goal is unlocated
            if self.blocked_seen:
                # linear obstacles are known: the straight line to the goal may
                # cross one, so follow the map's route (the next diverting target)
                ctx.log.info("diverting target %s reached: asking for the next one", self.current)
                self.ask(ctx, failed=False, continuing=True)
                return
            else:  # a diverting target reached: back to the goal
                ctx.log.info("diverting target %s reached: back to %d", self.current, self.goal)
                self.announce(ctx, LandmarkTarget(code=self.goal))
        if self.state is State.DONE:
            return
        if self.p.progress_time_s > 0 and self.check_progress(ctx):
            return
        self.BEHAVIOUR[self.state](self, ctx, st, on_current)

    def check_progress(self, ctx: Context) -> bool:
        """The progress check (``progress_time_s``): True when it gave the way up."""
        if self.state not in (State.NAVIGATE, State.DIRECTION, State.ASKING):
            return False
        ref = self.progress_ref
        if ref is None or math.hypot(self.x - ref[1], self.y - ref[2]) >= self.p.progress_radius_m:
            self.progress_ref = (ctx.now, self.x, self.y)
            return False
        if ctx.now - ref[0] < self.p.progress_time_s or self.state is State.ASKING:
            return False
        ctx.log.info("no progress for %.0f s (within %.2f m): giving up %s and turning around",
                     ctx.now - ref[0], self.p.progress_radius_m, self.current)
        self.no_progress += 1
        self.give_up(ctx)
        self.motion_wins.clear()
        self.turn_around(ctx)
        return True

    def _idle(self, ctx, st, on_current) -> None:
        pass

    def _scan(self, ctx, st, on_current) -> None:
        """Stop and look around (at the start, or when the target is lost)."""
        pans = self.scan_first + scan_positions(self.p.scan_pans_deg, self.p.scan_tilt_deg,
                                                self.p.lost_scan_tilts_deg, self.scan_reason)
        i = int((ctx.now - self.state_t) / self.p.scan_dwell_s)
        if self.scan_reason is ScanReason.LOST and on_current and st.imprecision <= self.p.imprecision_ok:
            self.transition(ctx, State.NAVIGATE)
            return
        if self.scan_reason is ScanReason.LOST and on_current and self.start_reframe(ctx, st):
            return  # an estimate came during the scan: too close to frame from here
        if i >= len(pans):
            if self.scan_reason is ScanReason.INITIAL:
                self.announce(ctx, LandmarkTarget(code=self.goal))
                self.transition(ctx, State.NAVIGATE)
            elif self.scan_reason is ScanReason.BLOCKED:
                self.ask(ctx, failed=False)  # with what the scan added to the map
            elif on_current and st.imprecision <= self.p.imprecision_threshold:
                self.transition(ctx, State.NAVIGATE)
            else:
                self.ask(ctx)
            return
        self.bid(ctx, "motion", Stop())
        self.bid(ctx, "camera", Look(pan=math.radians(pans[i][0]), tilt=math.radians(pans[i][1])))

    def blocked_window(self) -> float:
        """How long the Pilot must keep the motion for the robot to count as blocked."""
        w = self.p.blocked_window_wall_s
        return w if w is not None and self.blocked_seen else self.p.blocked_window_s

    def pilot_share(self, now: float) -> float:
        """The Pilot's share of the motion decisions over the blocked window."""
        self.motion_wins, share = pilot_share(self.motion_wins, now, self.blocked_window(), self.p.blocked_fill_s)
        return share

    def _navigate(self, ctx, st, on_current) -> None:
        if not on_current:
            return
        if self.pilot_share(ctx.now) >= self.p.blocked_fraction:
            ctx.log.info("the Pilot keeps avoiding: blocked, asking for a diverting target")
            self.motion_wins.clear()
            self.ask(ctx, blocked=True)
            return
        if st.imprecision > self.p.imprecision_threshold:
            if self.high_since is None:
                self.high_since = ctx.now
            if ctx.now - self.high_since >= self.p.lost_hold_s:
                self.high_since = None
                self.lost_scan_times = [t for t in self.lost_scan_times if ctx.now - t <= self.p.lost_window_s]
                if self.current == LandmarkTarget(code=NONEXISTENT):
                    self.ask(ctx)  # the device of 5.4: the phantom target is "lost", ask again
                elif len(self.lost_scan_times) >= self.p.lost_scans:
                    # scanned for it, found it, lost it again as the robot moved: scanning
                    # once more from about here would find and lose it again
                    ctx.log.info("target %s lost again after %d scans: asking for a diverting target",
                                 self.current, len(self.lost_scan_times))
                    self.lost_scan_times = []
                    self.ask(ctx)
                else:
                    self.lost_scan_times.append(ctx.now)
                    if self.start_reframe(ctx, st):
                        return
                    ctx.log.info("target %s lost (imprecision %.2f): scanning", self.current, st.imprecision)
                    self.transition(ctx, State.SCAN, ScanReason.LOST)
                    self.scan_first = first_looks(st, self.p.lost_first_tilts_deg, self.p.scan_pans_deg)
        else:
            self.high_since = None

    def start_reframe(self, ctx: Context, st: TargetStatus) -> bool:
        """Back off from a lost landmark believed closer than its label can be
        framed from (see the module doc); False when it is not."""
        t = self.current
        if (not self.p.reframe or self.reframed or not isinstance(t, LandmarkTarget) or t.code == NONEXISTENT
                or st.heading is None or st.distance is None):
            return False
        d = mid(st.distance)
        need = frame_distance(label_scale(self.p.label_scales, t.code), math.radians(self.p.reframe_margin_deg))
        if d >= need:
            return False
        bearing = wrap_atan2(self.yaw + st.heading)
        self.reframe_xy = (self.x + d * math.cos(bearing), self.y + d * math.sin(bearing))
        self.reframe_d = need + self.p.reframe_slack_m
        self.reframe_phase = "away"
        self.reframed = True  # once until the target is found again (or another announced)
        self.reframes += 1
        ctx.log.info("target %s lost %.2f m away, too close to frame its label: backing off to %.2f m",
                     t, d, self.reframe_d)
        self.transition(ctx, State.REFRAME)
        return True

    def _reframe(self, ctx, st, on_current) -> None:
        """Turn away from the believed landmark, back off to the frame
        distance, turn back towards it, then scan, looking that way first."""
        tx, ty = self.reframe_xy
        away = math.atan2(self.y - ty, self.x - tx)
        tol = math.radians(self.p.turn_tolerance_deg)

        def timed_out() -> bool:  # each phase has its own time
            return ctx.now - self.state_t > self.p.reframe_timeout_s

        if self.reframe_phase == "away":
            err = wrap_atan2(away - self.yaw)
            if abs(err) <= tol or timed_out():
                self.reframe_phase, self.state_t = "back", ctx.now
            else:
                self.bid(ctx, "motion", Move(direction=err, speed=self.p.turn_speed))
                return
        if self.reframe_phase == "back":
            if math.hypot(self.x - tx, self.y - ty) >= self.reframe_d or timed_out():
                self.reframe_phase, self.state_t = "face", ctx.now
            else:
                self.bid(ctx, "motion", Move(direction=wrap_atan2(away - self.yaw), speed=self.p.direction_speed))
                return
        err = wrap_atan2(away + math.pi - self.yaw)
        if abs(err) > tol and not timed_out():
            self.bid(ctx, "motion", Move(direction=err, speed=self.p.turn_speed))
            return
        ctx.log.info("backed off from %s: scanning", self.current)
        self.transition(ctx, State.SCAN, ScanReason.LOST)
        # look at it first (the pan is what is left of the turn back): at the Target Tracker's tilt for its
        # label (if measured), then the lost tilts
        pan = err
        tilts = list(self.p.lost_first_tilts_deg)
        if st is not None and st.tilt is not None and on_current:
            tilts.insert(0, round(math.degrees(st.tilt), 1))
        lim = max(abs(p) for p in self.p.scan_pans_deg)
        self.scan_first = [(max(-lim, min(lim, math.degrees(pan))), tilt) for tilt in tilts]

    def _asking(self, ctx, st, on_current) -> None:
        self.bid(ctx, "motion", Stop())
        if ctx.now - self.pending_t > self.p.reply_timeout_s:
            self.pending = None
            self.on_diverting(ctx, None)

    def _turn(self, ctx, st, on_current) -> None:
        err = wrap_atan2(self.turn_goal - self.yaw)
        if abs(err) <= math.radians(self.p.turn_tolerance_deg) or ctx.now - self.state_t > self.p.turn_timeout_s:
            self.direction_goal = self.turn_goal  # then move that way, to see the world from elsewhere
            self.transition(ctx, State.DIRECTION)
            return
        self.bid(ctx, "motion", Move(direction=err, speed=self.p.turn_speed))

    def _direction(self, ctx, st, on_current) -> None:
        if ctx.now - self.state_t > self.direction_s:
            self.transition(ctx, State.NAVIGATE)  # the phantom target's imprecision will wake us
            return
        self.bid(ctx, "motion", Move(direction=wrap_atan2(self.direction_goal - self.yaw), speed=self.p.direction_speed))

    # what each state does at a tick (DONE does nothing)
    BEHAVIOUR: ClassVar[dict[State, Callable]] = {State.IDLE: _idle, State.SCAN: _scan, State.NAVIGATE: _navigate, State.ASKING: _asking,
                 State.TURN: _turn, State.DIRECTION: _direction, State.REFRAME: _reframe}

    def status_extra(self) -> dict[str, int]:
        return {"bids": self.bids, "diverting_targets": self.diverting, "reframes": self.reframes,
                "no_progress": self.no_progress}
