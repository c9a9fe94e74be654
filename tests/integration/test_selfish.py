"""The paper's "selfish agent": an agent that always bids its maximum cannot
drive the robot into an obstacle, and a bid above its bidder's cap is refused.

The whole system runs in-process (``run_trial``, lockstep, deterministic) with
one extra navigation agent, ``selfish``, that bids ``move(direction=0)`` (straight
ahead, whatever the robot's heading) at its Communicator cap every period.  A
box stands right in front of the start, the target beyond it.  Safety rests on
the caps' order: the Pilot's avoidance bid (0.95) is above every navigation
cap, so near an obstacle the Pilot knows of the Communicator's forwarded bid
loses.  A control run with the Pilot's avoidance bid set below the selfish cap
shows the robot then does hit the box.

The Communicator refusing a bid over its cap, on a local bus: tests/unit/test_selfish_cap.py.
"""
from __future__ import annotations

from collections import Counter

import pytest

from schemas.messages import Bid, Decision, Move, ServiceStatus
from services.launch import registry
from services.communicator import CommunicatorParams
from services.runtime.service import Service
from services.launch.trial import run_trial

SELFISH_CAP = 0.8


class Selfish(Service):
    """Always bids its maximum to go straight ahead (or ``bid``, to test the cap)."""

    name = "selfish"
    outputs = ("nav_bid",)
    period = 0.1
    bid = SELFISH_CAP

    def on_tick(self, ctx):
        ctx.publish("nav_bid", Bid, bidder="selfish", resource="motion", action=Move(direction=0.0, speed=1.0),
                    value=self.bid, ttl=0.5)


class Greedy(Selfish):
    bid = 1.0  # above its cap: every bid is refused


SCENARIO = """\
name: selfish_{kind}
class: {cls}
arena: {{width: 8.0, height: 6.5}}
target: 21
landmarks:
  - {{code: 21, x: 6.8, y: 3.25, scale: 2.0, label_z: 0.60}}
{extra}starts:
  - {{x: 1.0, y: 3.25, theta: 0}}
"""


def _scenario(tmp_path, kind: str) -> str:
    """``landmark``: a landmark box (seen by Vision) 1.6 m ahead of the start; ``box``: an invisible box there."""
    extra = {"landmark": "  - {code: 5, x: 2.6, y: 3.25}\n",
             "box": "obstacles:\n  - {type: box, x: 2.6, y: 3.25, w: 0.4, h: 0.4}\n"}[kind]
    path = tmp_path / f"selfish_{kind}.yaml"
    path.write_text(SCENARIO.format(kind=kind, cls=1 if kind == "landmark" else 2, extra=extra))
    return str(path)


def _run(tmp_path, monkeypatch, kind, agent=Selfish, pilot=None, max_time=15.0):
    """One trial with the extra agent; per tick: (time, pose, shapes touched, motion winner, distance to lm 5)."""
    real_load = registry.load
    monkeypatch.setattr(registry, "load", lambda n: agent if n == "selfish" else real_load(n))
    caps = {**CommunicatorParams().caps, "selfish": SELFISH_CAP}
    params = {"communicator": {"caps": caps}}
    if pilot:
        params["pilot"] = pilot
    ref, ticks, winner, status = {}, [], {}, []

    def on_decision(k, p, a):
        d = Decision.model_validate_json(p)
        if d.resource == "motion":
            winner["now"] = d.origin if d.winner == "communicator" else d.winner

    def on_odom(k, p, a):
        w = ref["referee"].driver.world
        ticks.append((w.time, w.pose, w.touching(), winner.get("now")))

    rec = run_trial(_scenario(tmp_path, kind), services=(*registry.DEFAULT_SERVICES, "selfish"), params=params,
                    max_time=max_time, timeout=60,
                    taps=[("qnav/r1/coordinator/decision", on_decision), ("qnav/r1/base/odom", on_odom),
                          ("qnav/r1/communicator/status", lambda k, p, a: status.append(ServiceStatus.model_validate_json(p)))],
                    on_build=lambda r: ref.__setitem__("referee", r))
    return rec, ticks, status


def _contacts(ticks, label):
    """Contact episodes with ``label``: (time, the motion winner when it began)."""
    out, before = [], False
    for t, _pose, touching, win in ticks:
        now = label in touching
        if now and not before:
            out.append((t, win))
        before = now
    return out


@pytest.mark.timeout(90)
def test_a_selfish_agent_cannot_drive_the_robot_into_a_seen_obstacle(tmp_path, monkeypatch):
    rec, ticks, _ = _run(tmp_path, monkeypatch, "landmark")
    wins = rec["winning_bids"]["motion"]
    assert wins.get("selfish", 0) > wins.get("target_tracker", 0), wins  # it really steered
    near = [win for (t, (x, y, _), _, win) in ticks if abs(y - 3.25) < 0.6 and 1.6 <= x <= 2.6]
    assert near, "the robot never came near the box: the test would prove nothing"
    assert _contacts(ticks, "landmark 5") == []
    assert Counter(near).most_common(1)[0][0] == "pilot", Counter(near)  # the Pilot's avoidance won there
    assert rec["collisions"] == 0, rec


@pytest.mark.timeout(90)
def test_control_with_the_avoidance_bid_below_the_selfish_cap_the_robot_hits_the_box(tmp_path, monkeypatch):
    rec, ticks, _ = _run(tmp_path, monkeypatch, "landmark", pilot={"avoid_bid": 0.5})
    hits = _contacts(ticks, "landmark 5")
    assert hits and all(win == "selfish" for _, win in hits), hits


@pytest.mark.timeout(90)
def test_an_unseen_box_is_bumped_once_then_the_selfish_agent_cannot_drive_into_it_again(tmp_path, monkeypatch):
    """An invisible obstacle is found only by bumping it (class 2), so the
    first contact cannot be avoided.  After it, no contact with the box ever
    begins while the selfish agent holds the motion resource."""
    rec, ticks, _ = _run(tmp_path, monkeypatch, "box")
    hits = _contacts(ticks, "obstacles[0]")
    assert hits and hits[0][1] == "selfish", hits  # the first, unavoidable bump
    assert all(win != "selfish" for _, win in hits[1:]), hits
    assert rec["winning_bids"]["motion"].get("selfish", 0) > 0


@pytest.mark.timeout(90)
def test_a_bid_above_the_cap_never_wins_and_is_counted(tmp_path, monkeypatch):
    rec, _, status = _run(tmp_path, monkeypatch, "landmark", agent=Greedy, max_time=8.0)
    assert "selfish" not in rec["winning_bids"]["motion"]
    assert status and status[-1].rejects_by_reason.get("over_cap", 0) >= 50, status[-1]
