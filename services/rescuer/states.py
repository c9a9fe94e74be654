"""The Rescuer's states and the pure parts of its behaviour (no transport).

The Rescuer is a state machine: :class:`State` names its states, and
:meth:`services.rescuer.service.Rescuer.transition` is the one way from one
to another.  Each tick runs the behaviour of the state it is in.
"""
from __future__ import annotations

import math
from enum import StrEnum

from schemas.messages import EdgeTarget, LandmarkTarget

NONEXISTENT = 0  # landmark codes are 1..30: code 0 is never seen


class State(StrEnum):
    IDLE = "idle"            # no goal: nothing to do
    SCAN = "scan"            # stopped, looking around (see ScanReason)
    NAVIGATE = "navigate"    # the announced target is being reached (the Target Tracker steers)
    ASKING = "asking"        # stopped, waiting for the Map Manager's diverting target
    TURN = "turn"            # turning around (section 5.4), then DIRECTION
    DIRECTION = "direction"  # moving along a direction, chasing the non-existent landmark
    REFRAME = "reframe"      # backing off from a lost landmark too close to frame, then SCAN
    DONE = "done"            # the goal is reached


class ScanReason(StrEnum):
    INITIAL = "initial"  # at the start: then announce the goal
    LOST = "lost"        # the target's imprecision stayed high: found again, navigate; else ask
    BLOCKED = "blocked"  # the way to the goal failed twice: then ask, with what the scan added to the map


def as_target(dt):
    """The target a diverting target announces (None: a direction, none, no answer)."""
    if dt is not None and dt.kind == "edge":
        return EdgeTarget(left=dt.left, right=dt.right)
    if dt is not None and dt.kind == "landmark":
        return LandmarkTarget(code=dt.code)
    return None


def scan_positions(pans_deg, tilt_deg: float, lost_tilts_deg, reason: ScanReason) -> list[tuple[float, float]]:
    """The (pan, tilt) positions of a scan, degrees: the pans at the scan's
    tilt; for a lost target at each of the lost tilts, every other row of
    pans reversed (no swing back)."""
    tilts = lost_tilts_deg if reason == ScanReason.LOST and lost_tilts_deg else (tilt_deg,)
    return [(p, t) for k, t in enumerate(tilts) for p in (pans_deg if k % 2 == 0 else pans_deg[::-1])]


def first_looks(status, tilts_deg, pans_deg, tilt_tol_deg: float = 5.0) -> list[tuple[float, float]]:
    """The looks a scan for a lost landmark starts with: towards its still
    estimated heading (``status``, the Target Tracker's), at each tilt, the
    pan held within the scan's own pans; before them, at the Target
    Tracker's tilt for the label (a close, high label lies between the
    tilts: 25 and 50 degrees each frame only part of it), unless one of the
    tilts is within ``tilt_tol_deg`` of it; none for an edge or without a heading."""
    t = status.target if status is not None else None
    if not tilts_deg or t is None or t.kind != "landmark" or status.heading is None:
        return []
    lim = max(abs(p) for p in pans_deg)
    pan = max(-lim, min(lim, math.degrees(status.heading)))
    looks = [(pan, tilt) for tilt in tilts_deg]
    if status.tilt is not None:  # first at the height the label was seen at, if no tilt of the list frames it
        own = round(math.degrees(status.tilt), 1)
        if all(abs(own - tilt) > tilt_tol_deg for tilt in tilts_deg):
            looks.insert(0, (pan, own))
    return looks


def pilot_share(wins: list[tuple[float, bool]], now: float, window_s: float, fill_s: float) -> tuple[list, float]:
    """The Pilot's share of the motion decisions ``wins`` ((time, won by the
    Pilot)) over the last ``window_s``, 0 until they cover it to within
    ``fill_s``; returns the decisions kept and the share."""
    start = now - window_s
    wins = [(t, p) for t, p in wins if t >= start]
    if not wins or wins[0][0] > start + fill_s:
        return wins, 0.0  # not a whole window yet
    return wins, sum(p for _, p in wins) / len(wins)
