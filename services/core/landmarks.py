"""One picture of where the landmarks are, fused from the three sighting streams.

Three streams locate landmarks, egocentric and fuzzy (:class:`~schemas.messages.Sightings`):

* ``vision/sightings`` (stream ``"vision"``): seen in the camera now, the most precise;
* ``visual_memory/sightings`` (``"memory"``): remembered, moved by odometry;
* ``map_manager/locations`` (``"map"``): located by the map, seen or computed.

:class:`Landmarks` keeps the latest sighting of each landmark from each
stream, with the time it came.  Its rules, one code path for every service
that fuses the streams (the Pilot, the Target Tracker, the Map Manager and
the Risk Manager):

* **freshness**: a sighting counts while its age (now minus the time it
  came) is at most its stream's window (``fresh``: stream -> seconds, or
  the name of the service's parameter that holds them, read at each use so
  that a run-time change applies at once; a stream not named is not taken);
* **precedence** (:meth:`Landmarks.best`): a fresh sighting from the camera
  supersedes the others; else the least imprecise (equation 3) of the
  other fresh ones, a tie going to the stream first in :data:`PRECEDENCE`.

Two options say what differs between the services (each keeps what it did):

* ``frames=True``: a message is its stream's whole view, so a landmark it
  lacks is no longer sighted by that stream (the Map Manager's viewframes).
  Without it, a sighting stays until it is stale (the others).
* ``hold_s``: one location per landmark instead of one per stream, chosen
  as the sightings come: a sighting replaces the held one unless that came
  from a more precise stream less than ``hold_s`` ago (the Pilot; seconds,
  or a parameter's name).  With ``hold_s=0`` the held one is the latest
  from any stream (the Risk Manager).
  Precedence then is this choice, not :meth:`best`'s rule.
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any, Iterable, Mapping, Union

from services.core.fuzzy import Fuzzy, imprecision, mid

if TYPE_CHECKING:
    from schemas.messages import LandmarkSighting

# the key of each stream (below qnav/<robot>/) and its name here
STREAMS: dict[str, str] = {"vision/sightings": "vision", "visual_memory/sightings": "memory",
                           "map_manager/locations": "map"}
# most precise first
PRECEDENCE: tuple[str, ...] = ("vision", "memory", "map")
_RANK = {s: i for i, s in enumerate(PRECEDENCE)}

Seconds = Union[float, str]  # seconds, or the name of the parameter that holds them


class Sighted:
    """One stream's latest sighting of one landmark, and when it came."""

    __slots__ = ("stream", "time", "msg", "_distance", "_heading", "_xy")

    def __init__(self, stream: str, time: float, msg: "LandmarkSighting") -> None:
        self.stream, self.time, self.msg = stream, time, msg
        self._distance: Fuzzy | None = None
        self._heading: Fuzzy | None = None
        self._xy: tuple[float, float] | None = None

    @property
    def code(self) -> int:
        return self.msg.code

    @property
    def distance(self) -> Fuzzy:
        if self._distance is None:
            self._distance = Fuzzy.from_msg(self.msg.distance)
        return self._distance

    @property
    def heading(self) -> Fuzzy:
        if self._heading is None:
            self._heading = Fuzzy.from_msg(self.msg.heading)
        return self._heading

    @property
    def elevation(self) -> float | None:
        return self.msg.elevation

    @property
    def bearing(self) -> float:
        """The crisp heading (the core's midpoint)."""
        return mid(self.msg.heading)

    @property
    def xy(self) -> tuple[float, float]:
        """The crisp egocentric position (from the cores' midpoints)."""
        if self._xy is None:
            r, h = mid(self.msg.distance), mid(self.msg.heading)
            self._xy = (r * math.cos(h), r * math.sin(h))
        return self._xy


class Landmarks:
    """The landmarks' locations from the sighting streams (see the module doc)."""

    def __init__(self, fresh: Mapping[str, Seconds], *, params: Any = None, frames: bool = False,
                 hold_s: Seconds | None = None) -> None:
        unknown = set(fresh) - set(PRECEDENCE)
        if unknown:
            raise ValueError(f"unknown sighting streams {sorted(unknown)}; known: {', '.join(PRECEDENCE)}")
        if frames and hold_s is not None:
            raise ValueError("frames and hold_s do not go together: a held location is not a stream's view")
        self.params = params  # where windows given by name are read
        self.fresh_s = dict(fresh)
        self.streams = tuple(s for s in PRECEDENCE if s in fresh)
        self.frames = frames
        self.hold = hold_s is not None
        self.hold_s = hold_s
        self._by_stream: dict[str, dict[int, Sighted]] = {s: {} for s in self.streams}
        self._held: dict[int, Sighted] = {}

    def _seconds(self, v: Seconds) -> float:
        return getattr(self.params, v) if isinstance(v, str) else v

    def window(self, stream: str) -> float:
        """How long a sighting of ``stream`` stays fresh, s."""
        return self._seconds(self.fresh_s[stream])

    def stream_of(self, topic: str) -> str | None:
        """The stream a topic (``<service>/<topic>``) carries, if it is taken."""
        s = STREAMS.get(topic)
        return s if s in self.fresh_s else None

    # ------------------------------------------------------------ in
    def take(self, now: float, topic: str, sightings: Iterable["LandmarkSighting"]) -> str | None:
        """The sightings of one message on ``topic``; returns its stream (None: not taken)."""
        stream = self.stream_of(topic)
        if stream is None:
            return None
        if self.hold:
            rank, hold_s = _RANK[stream], self._seconds(self.hold_s)
            for sg in sightings:
                old = self._held.get(sg.code)
                if old is not None and hold_s > 0.0 and _RANK[old.stream] < rank and now - old.time < hold_s:
                    continue  # keep the more precise stream's while it is recent
                self._held[sg.code] = Sighted(stream, now, sg)
            return stream
        table = self._by_stream[stream]
        if self.frames:
            table.clear()
        for sg in sightings:
            table[sg.code] = Sighted(stream, now, sg)
        return stream

    # ------------------------------------------------------------ out
    def is_fresh(self, s: Sighted, now: float) -> bool:
        return now - s.time <= self.window(s.stream)

    def fresh(self, now: float, code: int) -> list[Sighted]:
        """Every fresh sighting of a landmark, in precedence order."""
        if self.hold:
            s = self._held.get(code)
            return [s] if s is not None and self.is_fresh(s, now) else []
        out = []
        for stream in self.streams:
            s = self._by_stream[stream].get(code)
            if s is not None and self.is_fresh(s, now):
                out.append(s)
        return out

    def best(self, now: float, code: int) -> Sighted | None:
        """The landmark's location now (None: no fresh one), by the precedence rule."""
        cands = self.fresh(now, code)
        if not cands:
            return None
        if len(cands) == 1 or cands[0].stream == "vision":
            return cands[0]
        return min(cands, key=lambda s: imprecision(s.distance, s.heading))

    def latest(self, code: int) -> Sighted | None:
        """The held location of a landmark however old (``hold_s`` only)."""
        return self._held.get(code)

    def view(self, now: float) -> dict[int, Sighted]:
        """Every landmark located now, by :meth:`best`.  Ordered as the
        streams' messages, least precise stream first (a landmark first sighted
        by a more precise stream comes after); held locations in the order
        their landmarks were first sighted."""
        if self.hold:
            return {c: s for c, s in self._held.items() if self.is_fresh(s, now)}
        codes: dict[int, None] = {}
        for stream in reversed(self.streams):
            for code, s in self._by_stream[stream].items():
                if self.is_fresh(s, now):
                    codes[code] = None
        return {code: self.best(now, code) for code in codes}
