"""Hostile traffic through a real bus (issue 14): every topic's model and every
key fed random and adversarial payloads, in-process on a LocalBus node and
through the bounded queue of a threaded host.  Nothing crashes, nothing
invalid reaches the service, every refused sample is counted exactly, the
queues stay bounded and the log gets one line per key per period."""
from __future__ import annotations

import logging
import threading

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from schemas import keys
from schemas import messages as m
from services.runtime.bus import LocalBus
from services.runtime.host import Host, Limits, SampleQueue
from services.runtime.node import LOCKSTEP_QUEUE_PER_KEY, Node, NodeParams, RejectLog
from tests.support.attack import BOUNDED_TOPICS, Sink, example, hostile_keys, key_of, maximal, payloads, sender_of
from tests.support.wait import wait_until

PATHS = sorted(keys.TOPICS)


def _node(clock: str = "realtime", **opts):
    bus = LocalBus()
    node = Node(Sink(), bus, clock=clock, options=NodeParams(**opts) if opts else None)
    node.open()
    # a real-time node says starting and active on its status as it opens, and the sink takes every topic, its
    # own status too: the counts start after them
    node.msgs_in = 0
    node.service.got.clear()
    return bus, node


def _reaches(node: Node, key: str) -> bool:
    exprs = node.input_exprs + [node.prefix + "*/param"]
    return any(keys.keyexpr_matches(e, key) for e in exprs)


def _accounted(node: Node) -> int:
    st_ = node.status_fields()
    assert st_["rejects"] == sum(st_["rejects_by_reason"].values())
    m.ServiceStatus(stamp=0.0, sender=node.name, seq=0, **st_)  # the status itself stays valid
    return node.msgs_in + node.rejects


# ------------------------------------------------------------ the schema's limits
def test_every_model_has_an_example_and_it_is_valid():
    for path, topic in keys.TOPICS.items():
        msg = example(topic.model, sender_of(path))
        assert topic.model.model_validate_json(msg.model_dump_json()) == msg


@pytest.mark.parametrize("path", BOUNDED_TOPICS)
def test_the_largest_valid_message_fits_its_topic(path):
    """What the system can produce at every limit still fits the payload size its subscribers accept."""
    topic = keys.TOPICS[path]
    data = maximal(path).model_dump_json().encode()
    assert len(data) <= topic.max_bytes, f"{path}: {len(data)} > {topic.max_bytes}"
    assert topic.model.model_validate_json(data).model_dump_json().encode() == data
    assert topic.max_bytes <= keys.MAX_SAMPLE_BYTES


def test_a_viewframe_holds_each_of_the_30_codes_at_most_once():
    s = example(m.Sightings, "vision").sightings[0]
    m.Sightings(stamp=0, sender="vision", sightings=tuple(s.model_copy(update={"code": c}) for c in range(1, 31)))
    with pytest.raises(ValueError):
        m.Sightings(stamp=0, sender="vision", sightings=(s, s))
    with pytest.raises(ValueError):
        m.LandmarkSighting.model_validate(s.model_dump() | {"code": 31})
    with pytest.raises(ValueError, match="at most 30"):
        m.Sightings.model_validate({"stamp": 0, "sender": "vision", "sightings": [s.model_dump()] * 100})


def test_a_frame_header_beyond_the_largest_frame_is_refused():
    ok = dict(stamp=0, sender="base", pan=0.0, tilt=0.0, hfov=0.8)
    m.CameraFrameHeader(width=1920, height=1080, **ok)
    with pytest.raises(ValueError):
        m.CameraFrameHeader(width=4096, height=4096, **ok)


# ------------------------------------------------------------ every topic, every key
@pytest.mark.parametrize("path", PATHS)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_hostile_payloads_on_every_topic_are_refused_and_counted(path, data):
    bus, node = _node()
    sink = node.service
    key = key_of(path)
    topic = keys.TOPICS[path]
    batch = data.draw(st.lists(payloads(path), min_size=1, max_size=8))
    for p in batch:
        if topic.binary:  # the payload is pixels; the header (attachment) is what is attacked
            bus.publish(key, b"\0" * 48, p)
        else:
            bus.publish(key, p)
    ignored = 0
    if path == "*/param":  # a valid request for another service is not this node's: ignored, not refused
        for p in batch:
            try:
                req = m.ParamRequest.model_validate_json(p)
            except ValueError:
                continue
            ignored += req.sender == "fuzzer" and req.service != node.name
    assert _accounted(node) + ignored == len(batch)
    model = topic.model
    for t, sender, msg in sink.got:
        assert type(msg) is model and msg.sender == sender == sender_of(path)


@settings(max_examples=60, deadline=None)
@given(batch=st.lists(st.tuples(hostile_keys, st.binary(max_size=200)), min_size=1, max_size=20))
def test_hostile_keys_never_crash_and_every_delivered_sample_is_counted(batch):
    bus, node = _node()
    reach = 0
    for k, p in batch:
        bus.publish(k, p)
        reach += _reaches(node, k)
    assert _accounted(node) == reach
    assert node.service.got == []  # random bytes are never a message


def test_a_sample_over_its_topics_size_is_dropped_before_parsing():
    bus, node = _node()
    bus.publish(key_of("pilot/cmd_vel"), b" " * (keys.TOPICS["pilot/cmd_vel"].max_bytes + 1))
    bus.publish(key_of("base/frame"), b"\0" * 48, b" " * (keys.MAX_HEADER_BYTES + 1))
    assert node.rejects_by_reason == {"too_large": 2}


def test_rejects_are_logged_once_per_key_per_period_and_counted_exactly(caplog):
    bus, node = _node(reject_log_period_s=60.0)
    with caplog.at_level(logging.WARNING, logger="qnav.node"):
        for i in range(2000):
            bus.publish(key_of("*/bid"), b"{not json" + bytes([i % 256]))
        for i in range(30):  # many keys: only the first few get a line of their own
            bus.publish(f"qnav/r1/fuzzer{i}/bid", b"x")
        node.close()  # the summaries are logged at the latest when the node closes
    lines = [r.getMessage() for r in caplog.records]
    assert node.rejects == 2030
    assert len(lines) <= 2 * 16 + 2, lines
    first = [ln for ln in lines if "key=qnav/r1/fuzzer/bid" in ln]
    assert len(first) == 2 and "reason=json_invalid" in first[0] and "1999 more" in first[1]


def test_the_status_has_room_for_every_reason():
    bus, node = _node()
    for i in range(200):
        node.reject("qnav/r1/x/bid", "x", f"reason_{i}")
    node.reject("qnav/r1/x/bid", "x", "not a name!")
    st_ = node.status_fields()
    assert st_["rejects"] == 201 and len(st_["rejects_by_reason"]) <= m.MAX_REASONS
    assert st_["rejects_by_reason"]["other"] == 201 - (m.MAX_REASONS - 1)


# ------------------------------------------------------------ lockstep: bounds valid traffic cannot reach
class LockstepSink(Sink):
    inputs = tuple(p for p in Sink.inputs if p != "clock/tick")  # a lockstep node takes the ticks itself


def test_lockstep_keeps_only_the_ticks_it_can_use():
    bus = LocalBus()
    node = Node(LockstepSink(), bus, clock="lockstep")
    node.open()
    bid = example(m.Bid, "fuzzer")
    k = key_of("*/bid")
    for t in (0, 1, 5, 10 ** 6):  # waiting for tick 0: stamps 0 and 1 may come, later ones not
        bus.publish(k, bid.model_copy(update={"stamp": t * node.dt}).model_dump_json().encode())
    for _ in range(m.MAX_PER_TICK + 3):
        bus.publish(k, bid.model_copy(update={"stamp": 0.0}).model_dump_json().encode())
    tick = keys.TOPICS["clock/tick"].key("r1")
    bus.publish(tick, m.Tick(stamp=0, sender="clock", tick=7, dt=node.dt).model_dump_json().encode())
    assert node.rejects_by_reason == {"early": 2, "too_many": 4, "unexpected_tick": 1}
    assert sum(len(v) for v in node._buf.values()) == m.MAX_PER_TICK + 1 and not node._ticks


def test_a_lockstep_participant_cannot_publish_more_than_a_tick_allows():
    from services.runtime.lockstep import Conductor

    class Chatty(Sink):
        name = "pilot"
        outputs = ("cmd_vel",)

        def on_tick(self, ctx):
            for _ in range(m.MAX_PER_TICK + 1):
                ctx.publish("cmd_vel", m.MotionCommand, v=0.1, w=0.0)

    bus = LocalBus()
    node = Node(Chatty(), bus)
    seen = []
    bus.subscribe("qnav/r1/pilot/cmd_vel", lambda k, p, a: seen.append(p))
    assert Host(bus, [node], Conductor(bus, ["pilot"], max_ticks=3), local=True).run(timeout=10)
    assert len(seen) == 3 * m.MAX_PER_TICK  # the one over the limit is refused, and the run goes on


# ------------------------------------------------------------ the host's bounded queue
@settings(max_examples=80, deadline=None)
@given(ops=st.lists(st.tuples(st.integers(0, 5), st.integers(0, 3000)), min_size=1, max_size=300),
       per_key=st.integers(1, 8), bytes_per_key=st.integers(3000, 12000))
def test_the_queue_is_bounded_newest_kept_and_every_sample_accounted(ops, per_key, bytes_per_key):
    dropped = []
    q = SampleQueue(on_drop=lambda t, k, item, reason: dropped.append(item))
    target = object()
    q.set_limits(target, Limits(per_key=per_key, bytes_per_key=bytes_per_key, keys=4, total_bytes=20000))
    for i, (k, n) in enumerate(ops):
        q.put(target, f"k{k}", ("item", i, k), n)
        assert all(q.depth(target, f"k{j}") <= per_key for j in range(6))
        assert sum(q._bytes.values()) <= 20000
    got = []
    while True:
        try:
            got.append(q.get_nowait())
        except Exception:
            break
    assert sorted(got + dropped) == sorted(("item", i, k) for i, (k, _) in enumerate(ops))
    for k in range(6):  # in order within a key, and what stays is the newest
        mine = [g[1] for g in got if g[2] == k]
        assert mine == sorted(mine)
        gone = [d[1] for d in dropped if d[2] == k]
        if mine and gone:
            assert max(gone) < min(mine)


def test_the_queue_serves_keys_in_turn():
    q = SampleQueue()
    t = object()
    q.set_limits(t, Limits(per_key=1000))
    for i in range(100):
        q.put(t, "flood", ("flood", i))
    q.put(t, "good", ("good", 0))
    assert [q.get_nowait()[0] for _ in range(2)] == ["flood", "good"]


def test_the_rate_limit_drops_a_senders_excess():
    q = SampleQueue(on_drop=lambda t, k, item, reason: None)
    t = object()
    q.set_limits(t, Limits(per_key=10 ** 6, rate_hz=1e-9, burst=5))
    for i in range(100):
        q.put(t, "qnav/r1/fuzzer/bid", i, 1, "fuzzer")
    q.put(t, "qnav/r1/pilot/bid", "pilot", 1, "pilot")  # another sender has its own bucket
    assert len(q) == 6 and q.dropped == 95


def test_lockstep_limits_hold_two_ticks_of_every_key():
    assert LOCKSTEP_QUEUE_PER_KEY >= 2 * m.MAX_PER_TICK
    bus, node = _node("lockstep")
    lim = Limits.for_node(node)
    assert lim.rate_hz is None and lim.per_key == LOCKSTEP_QUEUE_PER_KEY and lim.bytes_per_key == float("inf")


def test_a_threaded_host_under_a_flood_keeps_serving_and_counts_every_drop():
    """A LocalBus host that is not local runs the real loop with the bounded queue between the
    publishing thread and itself: a flood on one key, good traffic on another."""
    bus = LocalBus()
    sink = Sink()
    node = Node(sink, bus, clock="realtime", options=NodeParams(rate_per_sender_hz=1e-9, rate_burst=50,
                                                                 queue_per_key=8))
    host = Host(bus, [node])
    done = threading.Event()
    th = threading.Thread(target=lambda: (host.run(), done.set()), daemon=True)
    th.start()
    wait_until(lambda: bus._subs, 5, "the host subscribed")
    n = 5000
    for i in range(n):
        bus.publish("qnav/r1/fuzzer/bid", b"{garbage %d" % i)
        assert host._q.depth(node, "qnav/r1/fuzzer/bid") <= 8
    good = example(m.MotionCommand, "pilot").model_dump_json().encode()
    bus.publish(key_of("pilot/cmd_vel"), good)
    wait_until(lambda: any(t == "pilot/cmd_vel" for t, _, _ in sink.got), 5, "the good message arrived")
    wait_until(lambda: node.rejects == n, 5, "every flooded sample counted")
    by = node.status_fields()["rejects_by_reason"]
    assert by["rate_limited"] == n - 50 and sum(by.values()) == n
    host.request_stop()
    assert done.wait(5)


def test_a_sample_that_breaks_the_handler_does_not_end_the_loop(monkeypatch):
    bus = LocalBus()
    sink = Sink()
    node = Node(sink, bus, clock="realtime")
    host = Host(bus, [node])
    th = threading.Thread(target=host.run, daemon=True)
    th.start()
    wait_until(lambda: bus._subs, 5, "the host subscribed")
    real = node.decode

    def boom(key, payload, attachment):
        if payload == b"boom":
            raise RuntimeError("boom")
        return real(key, payload, attachment)

    monkeypatch.setattr(node, "decode", boom)
    bus.publish(key_of("pilot/cmd_vel"), b"boom")
    bus.publish(key_of("pilot/cmd_vel"), example(m.MotionCommand, "pilot").model_dump_json().encode())
    wait_until(lambda: any(t == "pilot/cmd_vel" for t, _, _ in sink.got), 5, "the next message arrived")
    assert node.rejects_by_reason == {"handler_error": 1} and th.is_alive()
    host.request_stop()
    th.join(5)


def test_reject_log_summaries_name_the_reasons(caplog):
    log_ = RejectLog("x", period_s=60.0)
    with caplog.at_level(logging.WARNING, logger="qnav.node"):
        for reason in ("a", "b", "b", "c"):
            log_.note("k", "s", reason)
        log_.flush()  # the period is not over: nothing yet
        assert len(caplog.records) == 1
        log_.flush(force=True)
    assert len(caplog.records) == 2
    assert "3 more" in caplog.records[1].getMessage() and "b 2, c 1" in caplog.records[1].getMessage()
