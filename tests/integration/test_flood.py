"""Hostile traffic over Zenoh (issue 14).

* Hypothesis feeds every topic hostile payloads through a real Zenoh session
  to a node hosted on its own loop: nothing crashes, every sample that
  reaches the node is either a valid message or counted as refused.
* A flood against a Coordinator process, smaller than ``qnav bench flood``'s:
  the status counts every dropped sample, the log has a handful of lines
  rather than one per sample, and the Coordinator still arbitrates.
* The router refuses a sample above the size limit and keeps the link.
Conditions, not timings: every wait is for something to happen.
"""
from __future__ import annotations

import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas import keys
from schemas import messages as m
from services.lab.bench_flood import garbage
from services.launch.supervisor import Supervisor, qnav_cmd
from services.runtime.bus import MAX_MESSAGE_BYTES, ZenohBus
from services.runtime.host import Host
from services.runtime.node import Node, NodeParams
from tests.support.attack import Sink, key_of, payloads
from tests.support.wait import wait_until
from tests.support.zenoh import Alive, wait_matched

PATHS = sorted(p for p in keys.TOPICS if p not in ("*/param", "*/status", "base/frame"))


class ZenohSink(Sink):
    # its own status would come back to it over Zenoh; parameter requests for others are ignored, not counted
    inputs = tuple(PATHS)


@pytest.fixture(scope="module")
def router():
    sup = Supervisor()
    try:
        yield sup.start_router()
    finally:
        sup.stop_all()


@pytest.fixture(scope="module")
def hosted(router):
    """A ZenohSink on its own real-time loop, its rate limit high enough that nothing here is rate-limited."""
    bus = ZenohBus(connect=[router])
    node = Node(ZenohSink(), bus, clock="realtime", options=NodeParams(rate_per_sender_hz=1e6, rate_burst=10 ** 6,
                                                                        queue_per_key=1000))
    host = Host(bus, [node])
    th = threading.Thread(target=host.run, daemon=True)
    th.start()
    pub = ZenohBus(connect=[router])
    try:
        Alive(pub).wait_up("sink")
        for p in PATHS:
            wait_matched(pub, key_of(p))
        yield node, pub, th
    finally:
        host.request_stop()
        th.join(10)
        pub.close()


@pytest.mark.timeout(300)
@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                  HealthCheck.too_slow])
@given(data=st.data())
def test_hostile_payloads_through_a_zenoh_session_are_counted(hosted, data):
    node, pub, th = hosted
    before = node.msgs_in + node.rejects
    batch = data.draw(st.lists(st.sampled_from(PATHS).flatmap(lambda p: st.tuples(st.just(p), payloads(p))),
                               min_size=1, max_size=30))
    for path, p in batch:
        pub.publish(key_of(path), p)
    wait_until(lambda: node.msgs_in + node.rejects - before >= len(batch), 20, "every sample counted")
    assert node.msgs_in + node.rejects - before == len(batch)
    assert th.is_alive()
    st_ = node.status_fields()
    assert st_["rejects"] == sum(st_["rejects_by_reason"].values())


@pytest.mark.timeout(120)
def test_the_router_refuses_an_oversize_sample_and_keeps_the_link(router, hosted):
    node, pub, th = hosted
    got = []
    sub = ZenohBus(connect=[router])
    try:
        sub.subscribe("qnav/r1/oversize/**", lambda k, p, a: got.append(len(p)))
        wait_matched(pub, "qnav/r1/oversize/x")
        for n in (10, MAX_MESSAGE_BYTES + 1024, 20):
            pub.publish("qnav/r1/oversize/x", b"x" * n)
        wait_until(lambda: 20 in got, 20, "the sample after the oversize one")
        assert got == [10, 20]
    finally:
        sub.close()


@pytest.mark.timeout(180)
def test_a_flood_on_one_key_is_counted_and_the_coordinator_keeps_arbitrating(tmp_path):
    n = 5000
    sup = Supervisor(log_dir=str(tmp_path))
    bus = None
    try:
        ep = sup.start_router()
        sup.start("coordinator", qnav_cmd("service", "coordinator", "--connect", ep))
        bus = ZenohBus(connect=[ep])
        Alive(bus).wait_up("coordinator")
        status: list[m.ServiceStatus] = []
        decisions: list[m.Decision] = []
        bus.subscribe("qnav/r1/coordinator/status", lambda k, p, a: status.append(m.ServiceStatus.model_validate_json(p)))
        bus.subscribe("qnav/r1/coordinator/decision", lambda k, p, a: decisions.append(m.Decision.model_validate_json(p)))
        wait_matched(bus, "qnav/r1/fuzzer/bid")
        for p, _ in garbage("qnav/r1/fuzzer/bid", n):
            bus.publish("qnav/r1/fuzzer/bid", p)
        wait_until(lambda: status and status[-1].rejects >= n, 30, "the status counting every flooded sample")
        last = status[-1]
        assert last.rejects == n == sum(last.rejects_by_reason.values())
        assert last.rejects_by_reason.get("rate_limited", 0) > 0  # the flood is far above a sender's rate
        # it still arbitrates: a valid Pilot bid wins the motion
        k = keys.key("r1", "pilot", "bid")

        def bid():
            bus.publish(k, m.Bid(stamp=time.time(), sender="pilot", bidder="pilot", resource="motion",
                                 action=m.Move(direction=0.3), value=0.9).model_dump_json().encode())
            return any(d.winner == "pilot" for d in decisions)

        wait_until(bid, 20, "a decision for the Pilot's bid after the flood", poll=0.1)
        seen = len(status)
        wait_until(lambda: len(status) > seen + 1, 10, "the status keeps coming")
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()
    logged = [ln for ln in (tmp_path / "coordinator.log").read_text().splitlines() if "dropped" in ln]
    assert 1 <= len(logged) <= 20, logged   # one line a key a second, not one a sample
