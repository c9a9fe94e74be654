"""What qnav tap shows, decoded and rendered without a bus (the tools against
a real router: tests/integration/test_tools.py)."""
from __future__ import annotations

import time

import pytest

from schemas.messages import Odometry
from services.tools.live import decode_sample, render_fuzzy, render_line
from tests.support.samples import BAD_BID
from tests.support.samples import cmd as _cmd
from tests.support.samples import frame as _frame
from tests.support.samples import fuzzy as _fuzzy


@pytest.mark.timeout(10)
def test_decode_and_render_without_a_bus():
    odo = Odometry(stamp=1.5, sender="base", seq=3, dx=_fuzzy(0.1, 0.02), dy=_fuzzy(0.0, 0.0), dyaw=_fuzzy(0.0, 0.01),
                   dt=0.05)
    d = decode_sample("qnav/r1/base/odom", odo.model_dump_json().encode(), None)
    assert d.ok and d.sender == "base"
    line = render_line(d, time.time())
    assert "qnav/r1/base/odom base #3 t=1.500" in line
    assert "dx=[0.08 (0.1) 0.12]" in line and "dy=0 " in line
    assert render_fuzzy(_fuzzy(2.0, 0.5)) == "[1.5 (2) 2.5]"
    bad = decode_sample("qnav/r1/pilot/bid", BAD_BID, None)
    assert not bad.ok and bad.reason == "missing"
    assert "REJECTED qnav/r1/pilot/bid from pilot: missing" in render_line(bad, time.time())
    wrong = decode_sample("qnav/r1/vision/cmd_vel", _cmd("r1", 0)[1], None)
    assert wrong.reason == "unknown_topic"
    spoof = decode_sample("qnav/r1/vision/bid", b"{}", None)
    assert not spoof.ok
    k, px, hdr = _frame("r1", 1)
    assert decode_sample(k, px, None).reason == "missing_header"
    f = decode_sample(k, px, hdr)
    assert f.ok and "<48 bytes>" in render_line(f, time.time())
    assert decode_sample("qnav/r1/pilot/cmd_vel", b"not json", None).reason == "json_invalid"
