"""The referee of a simulated trial: experiment bookkeeping, not a service.

It reads the simulator's truth (it lives in the simulator's process) and
the decisions on the bus, counts winning bids per agent as in the paper's
Table 1, and ends the trial when the Target Tracker declares the robot at
the target or the time runs out.  A trial succeeds when the Target Tracker
declares at-target and the true distance from the robot's centre to the
nearest point of the target box is at most ``success_distance``.
"""
from __future__ import annotations

import hashlib
from collections import Counter
from typing import Callable

from schemas.messages import Decision, TargetAnnouncement, TargetStatus, TrialEvent
from services.runtime.service import Context, Service

SUCCESS_DISTANCE_M = 0.6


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
        return {
            "scenario": self.scenario.name,
            "class": self.scenario.scenario_class,
            "start": self.start_index,
            "seed": self.seed,
            "mode": mode,
            "reached": self.reached,
            "failure": self.failure if self.ended else "aborted",
            "sim_time_s": round(self.end_time, 3),
            "wall_time_s": round(wall_time_s, 3),
            "path_length_m": round(float(w.path_length), 3),
            "final_distance_m": round(self.final_distance(), 3),
            "collisions": int(w.collisions),
            "diverting_targets": self.diverting,
            "winning_bids": {res: dict(sorted(c.items())) for res, c in self.winning.items()},
            "trajectory_sha256": trajectory_sha256(self.driver.trajectory),
        }
