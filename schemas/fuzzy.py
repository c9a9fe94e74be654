"""Wire form of a fuzzy number: its alpha-cuts at fixed levels.

The levels are part of the wire contract: every fuzzy number on the bus is
sent as ``lo[i], hi[i]``, the alpha-cut at ``ALPHA_LEVELS[i]``.  Level 0 is
the support, level 1 the core.  The 0.7 level is the one the paper uses for
imprecision (equations 3 and 6).
"""
from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field, model_validator

ALPHA_LEVELS: tuple[float, ...] = (0.0, 0.25, 0.5, 0.7, 0.85, 1.0)


class FuzzyMsg(BaseModel):
    """A fuzzy number as its nested alpha-cuts at ``ALPHA_LEVELS``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    lo: tuple[float, ...] = Field(min_length=len(ALPHA_LEVELS), max_length=len(ALPHA_LEVELS))
    hi: tuple[float, ...] = Field(min_length=len(ALPHA_LEVELS), max_length=len(ALPHA_LEVELS))

    @model_validator(mode="after")
    def _nested(self) -> "FuzzyMsg":
        lo, hi = self.lo, self.hi
        if not all(math.isfinite(v) for v in lo + hi):
            raise ValueError("alpha-cut bounds must be finite")
        tol = 1e-9
        for i in range(len(lo)):
            if lo[i] > hi[i] + tol:
                raise ValueError(f"alpha-cut {i}: lo {lo[i]} > hi {hi[i]}")
            if i and (lo[i] < lo[i - 1] - tol or hi[i] > hi[i - 1] + tol):
                raise ValueError(f"alpha-cut {i} is not inside the cut below it")
        return self
