"""The referee of a simulated trial: experiment bookkeeping, not a service.

It reads the simulator's truth (it lives in the simulator's process) and
the decisions on the bus, counts winning bids per agent as in the paper's
Table 1, and ends the trial when the Target Tracker declares the robot at
the target or the time runs out.  A trial succeeds when the Target Tracker
declares at-target and the true distance from the robot's centre to the
nearest point of the target box is at most ``SUCCESS_DISTANCE_M``.

Besides the outcome, every record says how efficient the trial was, from
the truth (the referee only observes: nothing here changes the trajectory):

* ``optimal_path_m``: the shortest collision-free path of the robot's
  footprint from the start into the success region (``sim/freespace.py``),
  computed once when the referee is made (cached per scenario and start);
  None when the target cannot be reached at all;
* ``path_ratio``: ``path_length_m / optimal_path_m`` (None when the optimum
  is 0 or there is none);
* ``target_bumps``: how many of the ``collisions`` were with the target's
  own box.  ``collisions`` counts every contact with any shape, the
  target's included, exactly as the physics counts them (one per contact,
  contacts with one shape less than 0.3 s apart counting once).
"""
from __future__ import annotations

import hashlib
import logging
import math
from collections import Counter
from typing import Callable

from schemas.messages import Decision, TargetAnnouncement, TargetStatus, TrialEvent
from services.runtime.service import Context, Service
from sim.freespace import SUCCESS_DISTANCE_M, optimal_path_m

log = logging.getLogger("qnav.referee")


def trajectory_sha256(traj) -> str:
    h = hashlib.sha256()
    for x, y, yaw in traj:
        h.update(f"{round(x, 3):.3f} {round(y, 3):.3f} {round(yaw, 3):.3f}\n".encode())
    return h.hexdigest()


class Referee(Service):
    name = "referee"
    inputs = ("target_tracker/tracking", "coordinator/decision", "rescuer/target")
    outputs = ("trial",)
    period = None

    def __init__(self, driver, scenario, *, start: int, seed: int, max_time: float,
                 on_end: Callable[[], None] | None = None) -> None:
        super().__init__()
        self.driver = driver
        self.scenario = scenario
        self.start_index = start
        self.seed = seed
        self.max_time = max_time
        self.on_end = on_end or (lambda: None)
        self.winning = {"motion": Counter(), "camera": Counter()}
        self.diverting = 0
        self.reached = False
        self.failure: str | None = None
        self.ended = False
        self.end_time = 0.0
        self.declared = False
        self.t0 = 0.0  # the clock at the start (wall time on a real-time clock)
        self.optimal_path_m = self._optimal_path()

    def _optimal_path(self) -> float | None:
        try:
            return float(optimal_path_m(self.scenario, self.start_index))
        except Exception as e:  # bookkeeping must never stop a trial
            log.warning("optimal path of %s start %d not computed: %s", self.scenario.name, self.start_index, e)
            return None

    @property
    def target_bumps(self) -> int | None:
        """How many of the World's collisions were with the target's own box."""
        world = getattr(self.driver, "world", None)
        if world is None:
            return None
        return world.collisions_with[f"landmark {self.scenario.target}"]

    def start(self, ctx: Context) -> None:
        self.t0 = ctx.now
        ctx.publish("trial", TrialEvent, event="start", scenario=self.scenario.name, start=self.start_index,
                    seed=self.seed)

    def on_message(self, ctx: Context, topic: str, sender: str, msg, payload) -> None:
        if self.ended:
            return
        if isinstance(msg, Decision) and msg.winner is not None:
            agent = msg.origin if msg.winner == "communicator" and msg.origin else msg.winner
            self.winning[msg.resource][agent] += 1
        elif isinstance(msg, TargetAnnouncement):
            self.diverting = max(self.diverting, msg.diverting)
        elif isinstance(msg, TargetStatus):
            tgt = msg.target
            if msg.at_target and tgt is not None and tgt.kind == "landmark" and tgt.code == self.scenario.target:
                self.declared = True
                d = self.final_distance()
                self.reached = d <= SUCCESS_DISTANCE_M
                self._end(ctx, None if self.reached else "false_arrival")

    def final_distance(self) -> float:
        return float(self.driver.world.distance_to_landmark(self.scenario.target))

    def on_tick(self, ctx: Context) -> None:
        if not self.ended and ctx.now - self.t0 >= self.max_time:
            self._end(ctx, "timeout")

    def _end(self, ctx: Context, failure: str | None) -> None:
        self.ended = True
        self.failure = failure
        self.end_time = ctx.now - self.t0
        ctx.publish("trial", TrialEvent, event="end", scenario=self.scenario.name, start=self.start_index,
                    seed=self.seed, reached=self.reached, failure=failure)
        self.on_end()

    def record(self, mode: str, wall_time_s: float) -> dict:
        w = self.driver.world
        opt = self.optimal_path_m
        return {
            "scenario": self.scenario.name,
            "class": self.scenario.scenario_class,
            "start": self.start_index,
            "seed": self.seed,
            "mode": mode,
            "camera": getattr(self.driver, "camera_mode", "render"),
            "reached": self.reached,
            "failure": self.failure if self.ended else "aborted",
            "sim_time_s": round(self.end_time, 3),
            "wall_time_s": round(wall_time_s, 3),
            "path_length_m": round(float(w.path_length), 3),
            "optimal_path_m": round(opt, 3) if opt is not None and math.isfinite(opt) else None,
            "path_ratio": (round(float(w.path_length) / opt, 3)
                           if opt is not None and math.isfinite(opt) and opt > 0 else None),
            "final_distance_m": round(self.final_distance(), 3),
            "collisions": int(w.collisions),
            "target_bumps": self.target_bumps,
            "diverting_targets": self.diverting,
            "winning_bids": {res: dict(sorted(c.items())) for res, c in self.winning.items()},
            "trajectory_sha256": trajectory_sha256(self.driver.trajectory),
        }
