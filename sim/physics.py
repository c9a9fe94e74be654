"""The robot's world in pymunk: a Pioneer 2 AT among static boxes and walls.

Top-down 2-D rigid-body simulation (no gravity).  The robot is a dynamic
0.5 x 0.5 m box of about 30 kg.  It is not driven by setting its velocity
(that sinks it ~0.27 m into walls) but through a kinematic *control body*
joined to it by a PivotJoint and a GearJoint with ``max_bias = 0`` and finite
``max_force``: the joints act as the wheels' traction, pulling the robot to
the commanded velocity with at most the force the tyres could give, so a wall
simply stops it (the pattern of pymunk's "tank" example).  Penetration into
walls stays around a centimetre.

Static shapes: the arena's boundary walls, the landmark boxes (0.30 * scale
square), box obstacles and wall obstacles (0.10 m thick).  All are found by
the bumpers; which is which is the simulator's secret.

Commands are in the body frame: forward speed ``v`` (m/s) and turn rate ``w``
(rad/s, CCW positive), clamped to ``MAX_V`` and ``MAX_W`` and reached with
bounded acceleration.  A little actuation noise, seeded, makes the robot not
quite do what it was told (as a real one).
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from typing import Literal

import numpy as np
import pymunk

from .scenario import ROBOT_LENGTH, ROBOT_WIDTH, Scenario

MAX_V = 0.5   # m/s, the Pilot's speed limit
MAX_W = 1.5   # rad/s

_ROBOT = 1      # collision types
_OBSTACLE = 2


def wrap_angle(a: float) -> float:
    """Angle in (-pi, pi]."""
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


@dataclass(frozen=True)
class PhysicsParams:
    max_v: float = MAX_V              # m/s, |v| is clamped to this
    max_w: float = MAX_W              # rad/s, |w| is clamped to this
    max_accel: float = 1.5            # m/s^2, the commanded speed ramps at most this fast
    max_ang_accel: float = 6.0        # rad/s^2
    mass: float = 30.0                # kg, Pioneer 2 AT
    length: float = ROBOT_LENGTH      # m, along the body x axis
    width: float = ROBOT_WIDTH        # m
    traction: float = 0.8             # tyre friction coefficient: PivotJoint max_force = traction m g
    turn_traction: float = 0.25       # m, lever arm: GearJoint max_force = traction m g * this
    substep: float = 1.0 / 200.0      # s, longest physics step
    iterations: int = 30              # pymunk solver iterations
    collision_slop: float = 0.002     # m, allowed overlap (pymunk's default 0.1 is for pixels)
    shape_friction: float = 0.5       # robot against boxes and walls (pymunk multiplies the two)
    speed_noise: float = 0.01         # relative sd of the achieved forward speed, per step
    turn_noise: float = 0.02          # relative sd of the achieved turn rate, per step
    curvature_noise: float = 0.01     # rad/m sd of an unwanted turn while driving, per step
    collision_debounce: float = 0.3   # s apart for two contacts with one shape to count twice


@dataclass(frozen=True)
class Bump:
    """A bumper contact: which bumper and where (egocentric and world frames).

    ``side`` is "front" when the contact point is in the robot's front half
    (x_ego >= 0), else "rear"; contacts on the flanks count by half.
    """

    side: Literal["front", "rear"]
    x_ego: float
    y_ego: float
    x_world: float
    y_world: float


@dataclass
class _Contact:
    x: float
    y: float
    depth: float = 0.0


class World:
    """The scenario's arena with the robot at one of its starts."""

    def __init__(self, scenario: Scenario, start_index: int = 0, seed: int = 0,
                 params: PhysicsParams | None = None):
        if not 0 <= start_index < len(scenario.starts):
            raise IndexError(f"start_index {start_index} out of range: {scenario.path} has "
                             f"{len(scenario.starts)} start(s)")
        self.scenario = scenario
        self.params = p = params or PhysicsParams()
        self._rng = np.random.default_rng(seed)
        self.time = 0.0
        self.path_length = 0.0
        self.collisions = 0
        self.collisions_with: Counter[str] = Counter()  # the same count by shape label ("landmark 21", ...)
        self._v_cmd = 0.0   # ramped set-points actually fed to the control body
        self._w_cmd = 0.0
        self._pending: list[Bump] = []
        self._touching: dict[pymunk.Shape, _Contact] = {}
        self._last_touch: dict[pymunk.Shape, float] = {}

        space = pymunk.Space()
        space.gravity = (0.0, 0.0)
        space.iterations = p.iterations
        space.collision_slop = p.collision_slop
        self.space = space

        start = scenario.starts[start_index]
        moment = pymunk.moment_for_box(p.mass, (p.length, p.width))
        self._body = body = pymunk.Body(p.mass, moment)
        body.position = (start.x, start.y)
        body.angle = start.yaw
        self._shape = shape = pymunk.Poly.create_box(body, (p.length, p.width))
        shape.friction = p.shape_friction
        shape.elasticity = 0.0
        shape.collision_type = _ROBOT

        self._control = control = pymunk.Body(body_type=pymunk.Body.KINEMATIC)
        control.position = body.position
        control.angle = body.angle
        pivot = pymunk.PivotJoint(control, body, (0, 0), (0, 0))
        pivot.max_bias = 0.0
        pivot.max_force = p.traction * p.mass * 9.81
        gear = pymunk.GearJoint(control, body, 0.0, 1.0)
        gear.max_bias = 0.0
        gear.max_force = p.traction * p.mass * 9.81 * p.turn_traction
        space.add(body, shape, control, pivot, gear)

        self._labels: dict[pymunk.Shape, str] = {}
        static = space.static_body
        polys: list[tuple[str, list]] = []
        polys += [("arena wall", w.corners()) for w in scenario.arena_walls()]
        polys += [(f"landmark {lm.code}", lm.corners()) for lm in scenario.landmarks]
        polys += [(f"obstacles[{i}]", ob.corners()) for i, ob in enumerate(scenario.obstacles)
                  if ob.type == "box"]
        polys += [(f"obstacles[{w.index}]", w.corners()) for w in scenario.walls]
        for label, corners in polys:
            s = pymunk.Poly(static, corners)
            s.friction = p.shape_friction
            s.elasticity = 0.0
            s.collision_type = _OBSTACLE
            space.add(s)
            self._labels[s] = label

        space.on_collision(_ROBOT, _OBSTACLE, begin=self._on_begin, post_solve=self._on_contact)
        self._motion_ref = self.pose

    # --- collision callbacks ------------------------------------------------------
    def _other(self, arbiter: pymunk.Arbiter) -> pymunk.Shape:
        a, b = arbiter.shapes
        return b if a is self._shape else a

    def _on_begin(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data) -> None:
        other = self._other(arbiter)
        last = self._last_touch.get(other)
        if last is None or self.time - last > self.params.collision_debounce:
            self.collisions += 1
            self.collisions_with[self._labels.get(other, "?")] += 1
        self._last_touch[other] = self.time
        self._on_contact(arbiter, space, data)

    def _on_contact(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data) -> None:
        pts = arbiter.contact_point_set.points
        if not pts:
            return
        x = sum(0.5 * (q.point_a.x + q.point_b.x) for q in pts) / len(pts)
        y = sum(0.5 * (q.point_a.y + q.point_b.y) for q in pts) / len(pts)
        depth = max(-q.distance for q in pts)
        other = self._other(arbiter)
        self._touching[other] = _Contact(x, y, depth)
        self._last_touch[other] = self.time

    # --- driving ----------------------------------------------------------------
    def step(self, dt: float, v: float, w: float) -> None:
        """Drive with forward speed v (m/s) and turn rate w (rad/s) for dt seconds."""
        if not (math.isfinite(dt) and math.isfinite(v) and math.isfinite(w)):
            raise ValueError(f"step({dt}, {v}, {w}): values must be finite")
        if dt < 0:
            raise ValueError(f"step: dt must be >= 0, got {dt}")
        if dt == 0:
            return
        p = self.params
        v_goal = max(-p.max_v, min(p.max_v, v))
        w_goal = max(-p.max_w, min(p.max_w, w))
        # the wheels do not quite do what they are told: one draw per command
        e_v, e_w, e_c = self._rng.standard_normal(3)
        v_goal *= 1.0 + p.speed_noise * e_v
        w_goal = w_goal * (1.0 + p.turn_noise * e_w) + p.curvature_noise * e_c * abs(v_goal)

        n = max(1, math.ceil(dt / p.substep - 1e-9))
        h = dt / n
        body, control = self._body, self._control
        self._touching.clear()
        for _ in range(n):
            self._v_cmd = _ramp(self._v_cmd, v_goal, p.max_accel * h)
            self._w_cmd = _ramp(self._w_cmd, w_goal, p.max_ang_accel * h)
            c, s = math.cos(body.angle), math.sin(body.angle)
            control.position = body.position
            control.angle = body.angle
            control.velocity = (self._v_cmd * c, self._v_cmd * s)
            control.angular_velocity = self._w_cmd
            x0, y0 = body.position
            self.space.step(h)
            self.time += h
            x1, y1 = body.position
            self.path_length += math.hypot(x1 - x0, y1 - y0)
        self._report_touching()

    def _report_touching(self) -> None:
        x, y, yaw = self.pose
        c, s = math.cos(yaw), math.sin(yaw)
        for contact in self._touching.values():
            dx, dy = contact.x - x, contact.y - y
            xe, ye = c * dx + s * dy, -s * dx + c * dy
            self._pending.append(Bump("front" if xe >= 0 else "rear", xe, ye, contact.x, contact.y))

    # --- what the simulator may read ---------------------------------------------------
    def bumps(self) -> list[Bump]:
        """Bumper contacts since the last call: one per touched shape per step."""
        out, self._pending = self._pending, []
        return out

    @property
    def pose(self) -> tuple[float, float, float]:
        """True pose (x, y, yaw) in the world frame."""
        x, y = self._body.position
        return (float(x), float(y), wrap_angle(self._body.angle))

    @property
    def velocity(self) -> tuple[float, float]:
        """True forward speed (m/s) and turn rate (rad/s)."""
        vx, vy = self._body.velocity
        a = self._body.angle
        return (vx * math.cos(a) + vy * math.sin(a), self._body.angular_velocity)

    def take_true_motion(self) -> tuple[float, float, float]:
        """True motion since the last call, in the body frame at the last call.

        This is what ``Odometry.measure`` takes.
        """
        x0, y0, a0 = self._motion_ref
        x1, y1, a1 = self._motion_ref = self.pose
        c, s = math.cos(a0), math.sin(a0)
        dx, dy = x1 - x0, y1 - y0
        return (c * dx + s * dy, -s * dx + c * dy, wrap_angle(a1 - a0))

    def distance_to_landmark(self, code: int) -> float:
        """Robot centre to the nearest point of landmark ``code``'s box (0 inside)."""
        lm = self.scenario.landmark(code)
        x, y, _ = self.pose
        half = lm.side / 2
        dx = max(abs(x - lm.x) - half, 0.0)
        dy = max(abs(y - lm.y) - half, 0.0)
        return math.hypot(dx, dy)

    def penetration(self) -> float:
        """Deepest overlap (m) of the robot with any static shape now (0 if none)."""
        deepest = 0.0
        for info in self.space.shape_query(self._shape):
            if info.shape is None or info.shape.body is self._body:
                continue
            for q in info.contact_point_set.points:
                deepest = max(deepest, -q.distance)
        return deepest

    def touching(self) -> list[str]:
        """Labels of the shapes the robot touches now (simulator truth, for debugging)."""
        return sorted(self._labels[s] for s in self._touching if s in self._labels)


def _ramp(current: float, goal: float, max_change: float) -> float:
    if goal > current:
        return min(goal, current + max_change)
    return max(goal, current - max_change)
