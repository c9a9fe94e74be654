"""The paper's Fig. 11 map: regions ABC, ABD, BDE, BEF, EFG (a fan around B,
then EFG), a convex map; the robot (the origin) is in ABC."""
from __future__ import annotations

import math

_B = (0.0, 0.0)
_FAN = {k: (3 * math.cos(math.radians(a)), 3 * math.sin(math.radians(a)))
        for k, a in (("C", 170), ("A", 130), ("D", 95), ("E", 60), ("F", 20))}
_RAW = {"B": _B, **_FAN, "G": (3.4, 2.0)}
_CX = sum(_RAW[k][0] for k in "ABC") / 3
_CY = sum(_RAW[k][1] for k in "ABC") / 3
FIG11 = {k: (x - _CX, y - _CY) for k, (x, y) in _RAW.items()}
FIG11_REGIONS = [("A", "B", "C"), ("A", "B", "D"), ("B", "D", "E"), ("B", "E", "F"), ("E", "F", "G")]
