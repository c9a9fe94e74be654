"""The paper's "selfish agent", the cap part: a bid above its bidder's cap
is refused, logged and counted (the whole system with a selfish agent:
tests/integration/test_selfish.py)."""
from __future__ import annotations

import logging
import time

from schemas import keys
from schemas.messages import Bid, Move, ServiceStatus
from services.communicator import Communicator
from services.runtime.bus import LocalBus
from services.runtime.node import Node

SELFISH_CAP = 0.8  # the selfish agent's Communicator cap, as in tests/integration/test_selfish.py


def test_over_cap_bid_is_refused_logged_and_counted_in_the_status(caplog):
    bus = LocalBus()
    c = Communicator({"caps": {"target_tracker": 0.8, "selfish": SELFISH_CAP}})
    node = Node(c, bus, clock="realtime")
    node.open()
    st: list[ServiceStatus] = []
    bus.subscribe("qnav/r1/communicator/status", lambda k, p, a: st.append(ServiceStatus.model_validate_json(p)))

    def bid(value):
        b = Bid(stamp=time.time(), sender="selfish", bidder="selfish", resource="motion", action=Move(direction=0.0), value=value)
        bus.publish(keys.key("r1", "selfish", "nav_bid"), b.model_dump_json().encode())

    with caplog.at_level(logging.WARNING):
        bid(0.95)
    lines = [r.getMessage() for r in caplog.records if "reason=over_cap" in r.getMessage()]
    assert len(lines) == 1 and "sender=selfish" in lines[0] and "value=0.95" in lines[0]
    assert c.arbiter.winner(node.ctx.now, "motion") == (None, 0)
    bid(SELFISH_CAP)  # at the cap: accepted
    assert c.arbiter.winner(node.ctx.now, "motion")[0].bid.value == SELFISH_CAP
    node.publish_status()
    assert st[-1].rejects == 1 and st[-1].rejects_by_reason == {"over_cap": 1} and st[-1].bids == 1
