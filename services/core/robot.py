"""The robot and its landmarks as the services know them, declared once.

* the body: ``ROBOT_SIDE_M``, the side of the Pioneer 2 AT's square
  footprint (``sim/physics.py`` builds the same 0.5 x 0.5 m box), and
  ``ROBOT_RADIUS_M``, its half diagonal;
* the camera head's limits, from the label standard (:mod:`schemas.label`,
  the wire contract): ``PAN_LIMIT`` and ``TILT_LIMIT`` in radians;
* the lockstep time step, ``STEP_S``;
* the landmarks' sizes: a scenario tells the services which labels are
  printed larger (``label_scales``, code -> scale, a parameter of every
  service that needs it, declared by :func:`label_scales_field`), and
  :func:`half_side` is half the side of a landmark's box.
"""
from __future__ import annotations

import math
from typing import Mapping

from pydantic import Field

from schemas import label as L

ROBOT_SIDE_M = 0.5  # the robot's square footprint, m
ROBOT_RADIUS_M = math.hypot(ROBOT_SIDE_M, ROBOT_SIDE_M) / 2  # 0.354 m: the footprint's reach at any heading
PAN_LIMIT = math.radians(L.PAN_LIMIT_DEG)  # the camera head pans within +-this, rad
TILT_LIMIT = math.radians(L.TILT_LIMIT_DEG)  # ... and tilts within +-this
STEP_S = 0.05  # the lockstep clock's step, simulated seconds

LABEL_SCALES_DOC = "code -> printed scale of the landmarks that are not standard (e.g. the double-size target)"


def label_scales_field():
    """The ``label_scales`` parameter, for a service's ``Params``:
    ``label_scales: dict[str, float] = label_scales_field()``."""
    return Field(default_factory=dict, description=LABEL_SCALES_DOC)


def label_scale(scales: Mapping[str, float], code: int) -> float:
    """The printed scale of landmark ``code`` (1.0 unless ``scales`` names it)."""
    return float(scales.get(str(code), 1.0))


def box_half_side(scale: float = 1.0) -> float:
    """Half the side of the box of a landmark of this scale, m."""
    return 0.5 * L.BOX_SIDE_M * scale


def half_side(code: int, scales: Mapping[str, float]) -> float:
    """Half the side of landmark ``code``'s box, m."""
    return box_half_side(label_scale(scales, code))


def frame_distance(scale: float = 1.0, margin: float = 0.0) -> float:
    """The distance from a landmark's box centre beyond which the camera,
    pointed at it head-on to within ``margin`` rad, frames the whole of its
    label's bars and code column (what Vision needs to read it): the sheet's
    half width against the horizontal half field of view less the margin,
    plus half the box.  Closer, a lost label cannot be found by looking."""
    half_fov = math.radians(L.CAMERA_HFOV_DEG) / 2 - margin
    if half_fov <= 0:
        raise ValueError(f"margin {margin} rad leaves no field of view")
    return box_half_side(scale) + 0.5 * L.SHEET_W_M * scale / math.tan(half_fov)


def clip_pan(pan: float) -> float:
    """A pan the camera head can reach."""
    return max(-PAN_LIMIT, min(PAN_LIMIT, pan))
