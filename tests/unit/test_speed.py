"""The fast paths of an in-process trial give the same results as the plain ones."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from pydantic import ValidationError

from schemas.fuzzy import FuzzyMsg
from schemas.messages import MotionCommand, Odometry
from services.core.fuzzy import Fuzzy
from services.runtime.bus import Encoded, LocalBus
from services.runtime.host import Host
from services.runtime.lockstep import Conductor
from services.runtime.node import Node
from services.runtime.service import Service
from services.vision import detector as D
from sim import camera as C


class Producer(Service):
    name = "pilot"
    outputs = ("cmd_vel",)

    def on_tick(self, ctx):
        ctx.publish("cmd_vel", MotionCommand, v=0.25, w=float(ctx.tick or 0) * 0.01)


class Consumer(Service):
    name = "base"
    inputs = ("pilot/cmd_vel",)

    def __init__(self):
        super().__init__()
        self.got = []

    def on_message(self, ctx, topic, sender, msg, payload):
        self.got.append(msg)


def test_in_process_messages_are_the_validated_message_and_equal_their_bytes():
    bus = LocalBus()
    seen = []
    bus.subscribe("qnav/r1/pilot/cmd_vel", lambda k, p, a: seen.append(p))
    c = Consumer()
    nodes = [Node(Producer(), bus), Node(c, bus)]
    assert Host(bus, nodes, Conductor(bus, ["pilot", "base"], max_ticks=5), local=True).run(timeout=10)
    assert c.got and all(type(p) is Encoded for p in seen)
    for p, msg in zip(seen, c.got):
        assert p.msg is msg                       # taken as built, not parsed again
        assert MotionCommand.model_validate_json(p) == msg
        assert bytes(p) == msg.model_dump_json().encode()


def test_plain_bytes_are_still_validated_on_the_local_bus():
    bus = LocalBus()
    c = Consumer()
    node = Node(c, bus, clock="realtime")
    node.open()
    good = MotionCommand(stamp=0.0, sender="pilot", v=0.1, w=0.0).model_dump_json().encode()
    bus.publish("qnav/r1/pilot/cmd_vel", good.replace(b'"v":0.1', b'"v":9.0'))     # out of range
    # bytes that carry a message of another type are parsed as bytes
    bus.publish("qnav/r1/pilot/cmd_vel", Encoded.of(good, FuzzyMsg(lo=(0.0,) * 6, hi=(0.0,) * 6)))
    assert node.rejects == 1 and len(c.got) == 1 and c.got[0].v == 0.1


def test_fuzzy_to_msg_is_checked_where_the_message_is_built():
    f = Fuzzy.triangular(1.0, 2.0, 3.5)
    assert f.to_msg() == FuzzyMsg(lo=tuple(f.lo.tolist()), hi=tuple(f.hi.tolist()))
    bad = Fuzzy(np.full(6, math.nan), np.ones(6), check=False).to_msg()
    ok = Fuzzy.crisp(0.0).to_msg()
    with pytest.raises(ValidationError):
        Odometry(stamp=0.0, sender="base", dx=bad, dy=ok, dyaw=ok, dt=0.05)
    with pytest.raises(ValidationError):        # a wrong number of cuts is refused at once
        Fuzzy(np.zeros(5), np.ones(5), check=False).to_msg()


def _stacked_transitions(rows, thresholds):
    R, W = rows.shape
    pad = np.zeros((len(thresholds) * R, W + 2), np.uint8)
    for ti, t in enumerate(thresholds):
        cv2.threshold(rows, t, 1, cv2.THRESH_BINARY_INV, dst=pad[ti * R:(ti + 1) * R, 1:-1])
    return np.flatnonzero(pad[:, 1:] != pad[:, :-1])


@pytest.mark.parametrize("thresholds", [D.DetectorParams().thresholds, (128,), (190, 25, 60, 60), (0, 254), (300, 40)])
def test_transitions_are_those_of_the_binarised_stack(thresholds):
    g = np.random.default_rng(5)
    rows = g.integers(0, 256, (40, 97)).astype(np.uint8)
    rows[:, :10] = 0          # ink at the left edge
    rows[:, -7:] = 255
    rows[3] = 20
    assert np.array_equal(D._transitions(rows, thresholds), _stacked_transitions(rows, thresholds))


def test_median_rows_is_numpy_median():
    g = np.random.default_rng(2)
    for n in (1, 2, 5, 8):
        x = g.integers(0, 255, (5, n)).astype(np.float32)
        assert np.array_equal(D._median_rows(x), np.median(x, axis=1))


def test_cached_scene_geometry_renders_the_same_frame():
    cam = C.Camera(world_seed=3)
    lms = [C.Landmark(5, 1.5, 0.2), C.Landmark(9, 2.5, -0.4, scale=2.0, label_z=0.8, yaw=0.3)]
    walls = C.box_walls(1.0, -0.6, 0.3, 0.3) + [C.Wall(0.8, 0.5, 2.0, 0.9, 0.4)]
    a = cam.render(0.0, 0.0, 0.3, 0.05, 0.1, lms, walls, rng=np.random.default_rng(1))
    C._STATIC_CACHE.clear()
    b = cam.render(0.0, 0.0, 0.3, 0.05, 0.1, lms, walls, rng=np.random.default_rng(1))
    c = cam.render(0.0, 0.0, 0.3, 0.05, 0.1, lms, walls, rng=np.random.default_rng(1))   # from the cache
    assert np.array_equal(a, b) and np.array_equal(b, c)
    assert D.detect(c)            # and the labels are there


def test_cut_at_a_fixed_level_is_the_interpolated_cut():
    g = np.random.default_rng(4)
    from services.core.fuzzy import LEVELS
    for _ in range(200):
        lo = np.sort(g.normal(0, 5, 6))
        f = Fuzzy(lo, lo[-1] + np.sort(g.uniform(0, 3, 6))[::-1])
        for a in LEVELS:
            assert f.cut(float(a)) == (float(np.interp(a, LEVELS, f.lo)), float(np.interp(a, LEVELS, f.hi)))
