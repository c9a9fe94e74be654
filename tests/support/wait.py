"""Waiting for a condition with a deadline, never for a fixed time."""
from __future__ import annotations

import time
from typing import Callable, TypeVar

T = TypeVar("T")


def wait_until(cond: Callable[[], T], timeout: float, what: str = "the condition", poll: float = 0.05) -> T:
    """Poll ``cond`` until it returns something true; that value.  Raises
    AssertionError naming ``what`` when ``timeout`` seconds pass first."""
    end = time.monotonic() + timeout
    while True:
        got = cond()
        if got:
            return got
        if time.monotonic() >= end:
            raise AssertionError(f"{what} did not happen within {timeout} s")
        time.sleep(poll)
