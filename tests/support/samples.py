"""Wire samples the tool tests publish and decode."""
from __future__ import annotations

from schemas import keys
from schemas.fuzzy import ALPHA_LEVELS, FuzzyMsg
from schemas.messages import CameraFrameHeader, MotionCommand

BAD_BID = b'{"stamp": 0, "sender": "pilot", "bidder": "pilot"}'  # no resource, action, value: rejected as "missing"


def fuzzy(c: float, w: float) -> FuzzyMsg:
    """A triangular fuzzy number around ``c``, half-width ``w`` at its base."""
    return FuzzyMsg(lo=tuple(c - w * (1 - a) for a in ALPHA_LEVELS), hi=tuple(c + w * (1 - a) for a in ALPHA_LEVELS))


def frame(robot: str, seq: int, w: int = 8, h: int = 6) -> tuple[str, bytes, bytes]:
    """A camera frame: its key, ``w*h`` pixel bytes and the header as attachment."""
    hdr = CameraFrameHeader(stamp=seq * 0.1, sender="base", seq=seq, width=w, height=h, pan=0.1, tilt=0.0, hfov=0.8)
    pixels = bytes((seq + i) % 256 for i in range(w * h))
    return keys.key(robot, "base", "frame"), pixels, hdr.model_dump_json().encode()


def cmd(robot: str, seq: int) -> tuple[str, bytes, None]:
    """A velocity command of the Pilot: key, JSON, no attachment."""
    m = MotionCommand(stamp=seq * 0.1, sender="pilot", seq=seq, v=0.25, w=-0.5)
    return keys.key(robot, "pilot", "cmd_vel"), m.model_dump_json().encode(), None
