"""The operator's command lines (pure: no transport, no thread)."""
from __future__ import annotations

import math

ALIASES = {"w": "forward", "forward": "forward", "a": "left", "left": "left", "d": "right", "right": "right",
           "s": "stop", "stop": "stop", "x": "release", "release": "release", "q": "quit", "quit": "quit",
           "exit": "quit"}
HELP = ("commands: w|forward, a|left, d|right, move DEG (egocentric, left positive), s|stop, "
        "x|release, q|quit")


def parse(line: str) -> tuple[str, float] | None:
    """One command line as ``(mode, degrees)``; None for an empty line; ValueError if not a command."""
    words = line.strip().lower().split()
    if not words:
        return None
    if words[0] == "move":
        if len(words) != 2:
            raise ValueError(f"'move' takes one direction in degrees, e.g. 'move 30' ({HELP})")
        try:
            deg = float(words[1])
        except ValueError:
            raise ValueError(f"'move {words[1]}': the direction must be a number of degrees") from None
        if not math.isfinite(deg) or not -180.0 <= deg <= 180.0:
            raise ValueError(f"'move {words[1]}': the direction must be within -180..180 degrees")
        return "move", deg
    if len(words) != 1 or words[0] not in ALIASES:
        raise ValueError(f"unknown command {line.strip()!r} ({HELP})")
    return ALIASES[words[0]], 0.0
