"""Bid arbitration shared by the Coordinator (robot level, paper Fig. 13-14)
and the Communicator (navigation level, section 5.5).

Per resource, the highest valid bid wins.  A bid is valid for its
time-to-live after it was received, so an agent that dies stops steering
within that time.  A bid from an unknown bidder, from a sender that is not
the bidder, or above the bidder's cap (the paper's "selfish agent") is
refused and logged.  Ties go to the bidder with the higher cap (an override
over the Pilot over Navigation), then to the name that sorts first.  A bid
lives its time-to-live from its stamp, so no hop can make it live longer.

Pure: no transport.  The service that runs it is
:class:`services.coordinator.service.ArbitrationService`.
"""
from __future__ import annotations

from dataclasses import dataclass

from schemas.messages import Bid


@dataclass
class Held:
    bid: Bid
    expires: float


class Arbiter:
    def __init__(self, caps: dict[str, float]) -> None:
        self.caps = dict(caps)
        self.held: dict[tuple[str, str], Held] = {}
        self.accepted = 0
        self.refused = 0
        self.last: dict[str, tuple | None] = {}

    def offer(self, now: float, sender: str, bid: Bid) -> str | None:
        """Take a bid; return None if accepted, else the reason it was refused."""
        if bid.bidder != sender:
            reason = "bidder_mismatch"
        elif bid.bidder not in self.caps:
            reason = "unknown_bidder"
        elif bid.value > self.caps[bid.bidder] + 1e-12:
            reason = "over_cap"
        else:
            # a bid lives ttl from when it was made (its stamp), never longer than ttl from now
            self.held[(bid.resource, bid.bidder)] = Held(bid, min(now, bid.stamp) + bid.ttl)
            self.accepted += 1
            return None
        self.refused += 1
        return reason

    def changes_outcome(self, now: float, bid: Bid) -> bool:
        """Would this (just accepted) bid change who wins, or what they ask for?"""
        held, _ = self.winner(now, bid.resource)
        last = self.last.get(bid.resource)
        return held is not None and (last is None or last != (held.bid.bidder, held.bid.action))

    def mark(self, resource: str, held: "Held | None") -> None:
        """Remember the outcome just published."""
        self.last[resource] = None if held is None else (held.bid.bidder, held.bid.action)

    def winner(self, now: float, resource: str) -> tuple[Held | None, int]:
        """The winning live bid for ``resource`` and the number of live candidates."""
        live = [h for (res, _), h in self.held.items() if res == resource and h.expires > now + 1e-9]
        if not live:
            return None, 0
        # ties go to the bidder allowed to bid higher (teleop, then the Pilot, then Navigation)
        best = min(live, key=lambda h: (-h.bid.value, -self.caps.get(h.bid.bidder, 0.0), h.bid.bidder))
        return best, len(live)

    def set_caps(self, caps: dict[str, float]) -> None:
        """New caps, at once: a held bid whose bidder is gone or now over its cap is dropped."""
        self.caps = dict(caps)
        for k in [k for k, h in self.held.items() if h.bid.value > self.caps.get(h.bid.bidder, -1.0) + 1e-12]:
            del self.held[k]

    def prune(self, now: float) -> None:
        for k in [k for k, h in self.held.items() if h.expires <= now]:
            del self.held[k]
