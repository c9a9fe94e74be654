"""Wheel odometry of the Pioneer 2 AT: noise and slip, larger when turning.

``Odometry.measure(true_dx, true_dy, true_dyaw)`` takes the robot's true
motion since the last call, in the body frame at the last call (x forward,
y left, yaw CCW), and returns the encoders' estimate of it with the spreads a
fuzzy motion message should carry: ``(dx, dy, dyaw, sx, sy, syaw)``.  Each
spread is the half-width of the support of a symmetric fuzzy number centred
on the measured value.

Error model (all errors independent, zero-mean Gaussian, drawn from the rng
given; for a motion of length ``d`` and turn ``a = |true_dyaw|``):

* along the motion, ``sd_along = k_along * d + k_along_turn * a``
  (encoder scale error, and tyres slipping when the skid-steered robot turns);
* across the motion, ``sd_across = k_across * d + k_across_turn * a``
  (skid: the four-wheel robot slides sideways when turning);
* heading, ``sd_yaw = k_yaw_turn * a + k_yaw_drift * d``
  (skid-steer slip makes turns the least reliable part of odometry, and
  uneven wheels make straight runs curve a little);
* plus a floor ``sd_min`` in each, for encoder quantisation.

Spreads are ``k_sigma`` (3.5) standard deviations: ``syaw = k_sigma * sd_yaw``
and the x/y spreads bound the along/across errors projected on the body axes
(``sx = k_sigma * (sd_along |ux| + sd_across |uy|)``, with ``u`` the unit
direction of motion).  So each of the three errors lies inside its spread
whenever the three Gaussian draws lie within 3.5 sd, which happens with
probability 0.99953**3 > 0.998 per measurement; the tests check >= 99 %.
The spreads grow with turning through the ``*_turn`` terms.

Deterministic: the same rng state and inputs give the same outputs.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from services.core.fuzzy import wrap_atan2


@dataclass(frozen=True)
class OdometryParams:
    k_along: float = 0.03        # sd per metre travelled, along the motion
    k_along_turn: float = 0.01   # m of sd per radian turned, along the motion
    k_across: float = 0.01       # sd per metre travelled, across the motion
    k_across_turn: float = 0.015  # m of sd per radian turned, across the motion
    k_yaw_turn: float = 0.06     # rad of sd per radian turned (slip when turning)
    k_yaw_drift: float = 0.015   # rad of sd per metre travelled
    sd_min: float = 1e-4         # floor (m or rad) for encoder quantisation
    k_sigma: float = 3.5         # spreads are this many sd


class Odometry:
    """Noisy wheel odometry; see the module docstring for the error model."""

    def __init__(self, rng: np.random.Generator | int | None = None,
                 params: OdometryParams | None = None):
        if rng is None or isinstance(rng, (int, np.integer)):
            rng = np.random.default_rng(rng)
        self.rng = rng
        self.params = params or OdometryParams()

    def sds(self, true_dx: float, true_dy: float, true_dyaw: float) -> tuple[float, float, float]:
        """Standard deviations (along, across, yaw) for a motion."""
        p = self.params
        d = math.hypot(true_dx, true_dy)
        a = abs(true_dyaw)
        return (p.k_along * d + p.k_along_turn * a + p.sd_min,
                p.k_across * d + p.k_across_turn * a + p.sd_min,
                p.k_yaw_turn * a + p.k_yaw_drift * d + p.sd_min)

    def measure(self, true_dx: float, true_dy: float, true_dyaw: float
                ) -> tuple[float, float, float, float, float, float]:
        """Measured (dx, dy, dyaw) and spreads (sx, sy, syaw) for a true motion."""
        if not all(math.isfinite(v) for v in (true_dx, true_dy, true_dyaw)):
            raise ValueError("odometry: true motion must be finite")
        p = self.params
        sd_al, sd_ac, sd_yaw = self.sds(true_dx, true_dy, true_dyaw)
        d = math.hypot(true_dx, true_dy)
        ux, uy = (true_dx / d, true_dy / d) if d > 1e-12 else (1.0, 0.0)
        e_al, e_ac, e_yaw = self.rng.standard_normal(3)
        e_al *= sd_al
        e_ac *= sd_ac
        e_yaw *= sd_yaw
        dx = true_dx + e_al * ux - e_ac * uy
        dy = true_dy + e_al * uy + e_ac * ux
        dyaw = true_dyaw + e_yaw
        k = p.k_sigma
        sx = k * (sd_al * abs(ux) + sd_ac * abs(uy))
        sy = k * (sd_al * abs(uy) + sd_ac * abs(ux))
        syaw = k * sd_yaw
        return (dx, dy, dyaw, sx, sy, syaw)


def compose(pose: tuple[float, float, float], motion: tuple[float, float, float]
            ) -> tuple[float, float, float]:
    """Apply an egocentric motion (dx, dy, dyaw) to a world pose (x, y, yaw)."""
    x, y, a = pose
    dx, dy, da = motion[:3]
    c, s = math.cos(a), math.sin(a)
    yaw = wrap_atan2(a + da)
    return (x + c * dx - s * dy, y + s * dx + c * dy, yaw)


def relative_motion(pose0: tuple[float, float, float], pose1: tuple[float, float, float]
                    ) -> tuple[float, float, float]:
    """The motion from pose0 to pose1, in pose0's body frame."""
    x0, y0, a0 = pose0
    x1, y1, a1 = pose1
    c, s = math.cos(a0), math.sin(a0)
    dx, dy = x1 - x0, y1 - y0
    da = wrap_atan2(a1 - a0)
    return (c * dx + s * dy, -s * dx + c * dy, da)
