"""The Target Tracker's equations (paper section 5.2), pure: no transport.

* :func:`imprecision_of`: eq. (6), ``I = (eps/2pi)^beta``;
* :func:`move_bid`: eq. (7), ``kappa1 (1 - I^(1/alpha))``;
* :func:`look_bid`: eq. (8), ``kappa2 sin(pi I)``;
* :func:`approach_look_bid`: beyond the paper, a look bid for the distance near the target;
* :func:`edge_crossing`: the bearing between an edge target's two landmarks
  and whether the robot has crossed the edge.
"""
from __future__ import annotations

import math

from services.core.fuzzy import TWO_PI, Fuzzy, polar_to_cartesian


def imprecision_of(eps: float, beta: float) -> float:
    """Equation (6): the imprecision of a location whose heading is ``eps`` wide."""
    return min(1.0, max(0.0, eps / TWO_PI)) ** beta


def move_bid(imp: float, kappa1: float, alpha: float) -> float:
    """Equation (7)."""
    return kappa1 * (1.0 - imp ** (1.0 / alpha))


def look_bid(imp: float, kappa2: float) -> float:
    """Equation (8)."""
    return kappa2 * math.sin(math.pi * imp)


def approach_look_bid(distance: Fuzzy, top: float, slow_distance: float) -> float:
    """Eq. (6) counts only the heading's imprecision, but arriving needs the
    distance.  Near the target (its distance's core within ``slow_distance``)
    a look bid of ``top``, above the Risk Manager's random looks, so that
    Vision keeps the label framed (and tilted to it) and refreshes the
    distance until the label is too close to read."""
    if distance.mid > slow_distance:
        return 0.0
    return top


def edge_crossing(left_distance: Fuzzy, left_heading: Fuzzy, right_distance: Fuzzy,
                  right_heading: Fuzzy) -> tuple[float, bool]:
    """For an edge target between L_l and L_r: the bearing of the edge's
    midpoint, and whether the robot (the origin) is on the left of the
    directed line L_l -> L_r (the edge is crossed)."""
    xl, yl = (f.mid for f in polar_to_cartesian(left_distance, left_heading))
    xr, yr = (f.mid for f in polar_to_cartesian(right_distance, right_heading))
    heading = math.atan2(0.5 * (yl + yr), 0.5 * (xl + xr))
    cross = (xr - xl) * (0.0 - yl) - (yr - yl) * (0.0 - xl)
    return heading, cross > 0.0
