"""The body-as-head executor's decisions (services/body_head): a fixed camera's looks become in-place turns."""
import math

from schemas.messages import Decision, Look, Move, Odometry, Stop
from services.body_head import BodyHead
from services.core.fuzzy import Fuzzy
from services.launch import registry
from services.runtime.testing import Harness

DEG = math.radians(1.0)


def look(h, pan_deg, origin="rescuer", value=0.9, ttl=0.5):
    h.deliver("coordinator/decision", "coordinator",
              Decision(stamp=h.now, sender="coordinator", resource="camera", winner="communicator", origin=origin,
                       action=Look(pan=pan_deg * DEG), value=value, ttl=ttl))


def nav(h, action, ttl=0.5):
    h.deliver("communicator/decision", "communicator",
              Decision(stamp=h.now, sender="communicator", resource="motion", winner="rescuer", origin="rescuer",
                       action=action, value=0.9, ttl=ttl))


def turned(h, deg):
    z = Fuzzy.crisp(0.0).to_msg()
    h.deliver("base/odom", "base", Odometry(stamp=h.now, sender="base", dx=z, dy=z,
                                            dyaw=Fuzzy.crisp(deg * DEG).to_msg(), dt=0.05))


def turn_bid(h):
    bids = h.take("bid")
    assert len(bids) <= 1
    if not bids:
        return None
    b = bids[0]
    assert b.bidder == "body_head" and b.resource == "motion" and isinstance(b.action, Move)
    assert b.action.speed == 0.0  # a turn in place
    return b


def test_a_look_while_standing_is_a_turn_towards_it_bid_at_the_looks_value():
    h = Harness(BodyHead())
    nav(h, Stop())
    look(h, 60, value=0.7)
    h.tick()
    b = turn_bid(h)
    assert math.isclose(b.action.direction, 60 * DEG) and b.value == 0.7
    turned(h, 40)            # the body turns under the look: 20 degrees left to go
    h.tick()
    assert math.isclose(turn_bid(h).action.direction, 20 * DEG)
    turned(h, 17)            # within the tolerance (6 degrees): done, no bid
    h.tick()
    assert turn_bid(h) is None


def test_a_scan_is_taken_in_the_frame_the_body_had_when_it_began():
    h = Harness(BodyHead())
    nav(h, Stop())
    look(h, 30)
    h.tick()
    assert math.isclose(turn_bid(h).action.direction, 30 * DEG)
    turned(h, 30)
    look(h, 60)              # the scanning agent's next pan, in the frame of the scan's start
    h.tick()
    assert math.isclose(turn_bid(h).action.direction, 30 * DEG)
    turned(h, 30)
    look(h, -30)             # the other side: back through the start
    h.tick()
    assert math.isclose(turn_bid(h).action.direction, -90 * DEG)


def test_another_agents_look_starts_a_new_run_from_where_the_body_is():
    h = Harness(BodyHead())
    nav(h, Stop())
    look(h, 90)
    h.tick()
    assert math.isclose(turn_bid(h).action.direction, 90 * DEG)
    turned(h, 90)
    look(h, 45, origin="risk_manager")
    h.tick()
    assert math.isclose(turn_bid(h).action.direction, 45 * DEG)


def test_no_turn_while_navigation_moves_nor_without_a_look_and_the_value_is_clipped():
    h = Harness(BodyHead())
    nav(h, Move(direction=0.0, speed=1.0))
    look(h, 90)
    h.tick()
    assert turn_bid(h) is None      # the robot is moving: a look is not a turn
    nav(h, Stop())
    look(h, 90, value=1.0)          # an operator's look (1.0): clipped to the executor's cap
    h.tick()
    assert turn_bid(h).value == BodyHead().p.bid_max
    h.advance(1.0)                  # the look's decision goes stale
    h.tick()
    assert turn_bid(h) is None


def test_a_trial_starts_the_executor_when_asked_and_the_coordinator_takes_its_bids():
    assert registry.trial_services({}) == (registry.DEFAULT_SERVICES, {})
    names, params = registry.trial_services({"body_head": {"bid_max": 0.91}})
    assert names == (*registry.DEFAULT_SERVICES, "body_head")
    assert params["coordinator"]["caps"] == {"pilot": 0.95, "communicator": 0.9, "teleop": 1.0, "body_head": 0.91}
    names, params = registry.trial_services({"coordinator": {"caps": {"pilot": 0.95, "communicator": 0.9}}},
                                            fixed_head=True)
    assert names[-1] == "body_head" and params["coordinator"]["caps"]["body_head"] == 0.92
