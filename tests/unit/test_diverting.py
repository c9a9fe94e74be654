"""Topological graph and diverting targets (paper 3.4, Figs. 11 and 12)."""
from __future__ import annotations

import math

import pytest

from services.map_manager.topo import INF, TopoGraph, diverting_target, enlarge, is_virtual
from services.map_manager.triangulation import Triangulation
from tests.support.figures import FIG11, FIG11_REGIONS


def _left_of_crossing(pts, region, left, right) -> bool:
    """Leaving ``region`` across left-right, is ``left`` on the robot's left?"""
    w = next(v for v in region if v not in (left, right))
    (lx, ly), (rx, ry), (wx, wy) = pts[left], pts[right], pts[w]
    mx, my = (lx + rx) / 2, (ly + ry) / 2
    dx, dy = mx - wx, my - wy
    return dx * (ly - my) - dy * (lx - mx) > 0 and dx * (ry - my) - dy * (rx - mx) < 0


def fig11():
    return Triangulation.from_triangles(FIG11, FIG11_REGIONS)


def test_fig11_map_is_valid_and_graph_has_unit_costs():
    t = fig11()
    assert [v for v in t.violations() if not v.startswith("low")] == []
    g = TopoGraph(t)
    assert len(g.regions) == 5 and len(g.arcs) == 4
    assert all(c == 1.0 for *_, c in g.arcs)


def test_fig11_diverting_target_is_edge_ab():
    t = fig11()
    got = diverting_target(t, "G")
    assert got == {"kind": "edge", "left": "A", "right": "B"}
    assert _left_of_crossing(FIG11, ("A", "B", "C"), "A", "B")
    g = TopoGraph(t)
    cost, path = g.shortest_path(g.region_of_point((0, 0)), g.regions_with("G"))
    assert cost == 4.0
    assert [frozenset(g.regions[i]) for i in path] == [frozenset(r) for r in FIG11_REGIONS]


def test_left_right_from_another_region():
    # move the robot into BEF (shift the map), target C: cross BE
    cx = sum(FIG11[v][0] for v in "BEF") / 3
    cy = sum(FIG11[v][1] for v in "BEF") / 3
    pts = {k: (x - cx, y - cy) for k, (x, y) in FIG11.items()}
    t = Triangulation.from_triangles(pts, FIG11_REGIONS)
    got = diverting_target(t, "C")
    assert got["kind"] == "edge" and {got["left"], got["right"]} == {"B", "E"}
    assert _left_of_crossing(pts, ("B", "E", "F"), got["left"], got["right"])


def test_robot_in_target_region_heads_for_target():
    assert diverting_target(fig11(), "C") == {"kind": "landmark", "code": "C"}


def test_target_in_no_region_gives_visible_landmark():
    got = diverting_target(fig11(), "Z", visible=["F", "D"], positions={**FIG11, "Z": (FIG11["D"][0] + 0.5, FIG11["D"][1] + 0.5)})
    assert got == {"kind": "landmark", "code": "D"}  # the visible landmark nearest the target
    assert diverting_target(fig11(), "Z", visible=[])["kind"] == "none"
    # only the target in sight: head for it
    assert diverting_target(fig11(), "Z", visible=["Z"], positions={**FIG11, "Z": (9.0, 9.0)}) == \
        {"kind": "landmark", "code": "Z"}


def test_unlocated_target_never_sends_back_to_a_landmark_looked_from():
    # the target hidden behind the landmark just reached: the next one in sight, then none
    got = diverting_target(fig11(), "Z", visible=["F", "D"], skip=["D"])
    assert got == {"kind": "landmark", "code": "F"}
    got = diverting_target(fig11(), "Z", visible=["F", "D"], skip=["D", "F"])
    assert got["kind"] == "none" and "no landmark in sight" in got["reason"]


def test_unlocated_target_never_sends_across_a_known_wall():
    # a wall A-B between the robot and landmark P; Q is clear.  P is nearer the target's estimate
    pos = {"A": (1.0, -2.0), "B": (1.0, 2.0), "P": (2.0, 0.0), "Q": (-1.0, 1.5), "Z": (3.0, 0.0)}
    t = Triangulation()
    got = diverting_target(t, "Z", visible=["P", "Q"], positions=pos)
    assert got == {"kind": "landmark", "code": "P"}
    got = diverting_target(t, "Z", blocked=[frozenset(("A", "B"))], visible=["P", "Q"], positions=pos)
    assert got == {"kind": "landmark", "code": "Q"}


def test_blocked_edge_costs_infinity_and_fig12_virtual_detour():
    t = fig11()
    blocked = [frozenset("AB")]
    g = TopoGraph(t, blocked)
    assert INF in [c for *_, c in g.arcs]
    got = diverting_target(t, "G", blocked=blocked)
    # the only real route is blocked: go around through virtual regions
    assert got["kind"] in ("direction", "edge")
    if got["kind"] == "edge":
        assert {got["left"], got["right"]} != {"A", "B"}
    else:
        assert -math.pi <= got["heading"] <= math.pi
        # away from the blocked edge AB (straight ahead): it must turn
        assert abs(got["heading"]) > 0.3


def test_fig12_robot_outside_the_map():
    pts = {k: (x + 6.0, y + 6.0) for k, (x, y) in FIG11.items()}  # the map ahead-left of the robot
    t = Triangulation.from_triangles(pts, FIG11_REGIONS)
    big = enlarge(t)
    assert [v for v in big.violations() if not v.startswith("low")] == []
    assert big.locate((0.0, 0.0))[0] is not None  # the robot is in a virtual region
    real = {frozenset(r) for r in FIG11_REGIONS}
    assert real <= {frozenset(r) for r in big.triangles()}  # real regions kept
    g = TopoGraph(big)
    virt_costs = {c for i, j, e, c in g.arcs if any(is_virtual(v) for v in g.regions[i] + g.regions[j])}
    assert virt_costs == {100.0}
    got = diverting_target(t, "G")
    start = g.region_of_point((0.0, 0.0))
    cost, path = g.shortest_path(start, g.regions_with("G"))
    assert 100.0 <= cost < INF
    e = g.shared_edge(path[0], path[1])
    if all(is_virtual(v) for v in e):  # two virtual landmarks: the edge's midpoint
        (ax, ay), (bx, by) = big.pos[e[0]], big.pos[e[1]]
        assert got == {"kind": "direction", "heading": pytest.approx(math.atan2(ay + by, ax + bx))}
        assert diverting_target(t, "G", virtual_pass=None) == got
    elif any(is_virtual(v) for v in e):  # one real: pass it 1 m out towards the virtual one
        (rx, ry), (vx, vy) = (big.pos[e[1]], big.pos[e[0]]) if is_virtual(e[0]) else (big.pos[e[0]], big.pos[e[1]])
        L = math.hypot(vx - rx, vy - ry)
        px, py = rx + min(1.0, L / 2) * (vx - rx) / L, ry + min(1.0, L / 2) * (vy - ry) / L
        assert got == {"kind": "direction", "heading": pytest.approx(math.atan2(py, px))}
        (ax, ay), (bx, by) = big.pos[e[0]], big.pos[e[1]]
        assert diverting_target(t, "G", virtual_pass=None) == {
            "kind": "direction", "heading": pytest.approx(math.atan2(ay + by, ax + bx))}
    else:
        assert got["kind"] == "edge" and {got["left"], got["right"]} == set(e)


def test_everything_blocked_reports_none():
    # the target O is enclosed by obstacles on all the edges around it
    pts = {"O": (0.0, 0.0), "N": (0.0, 2.0), "E": (2.0, 0.0), "S": (0.0, -2.0), "W": (-2.0, 0.0)}
    pts = {k: (x + 5.0, y + 5.0) for k, (x, y) in pts.items()}
    t = Triangulation.from_triangles(pts, [("O", "E", "N"), ("O", "N", "W"), ("O", "W", "S"), ("O", "S", "E")])
    blocked = [frozenset("EN"), frozenset("NW"), frozenset("WS"), frozenset("SE")]
    got = diverting_target(t, "O", blocked=blocked)
    assert got["kind"] == "none" and "blocked" in got["reason"]
    # with one side open the robot is sent around through the virtual regions
    got = diverting_target(t, "O", blocked=blocked[:3])
    assert got["kind"] in ("direction", "edge")


def test_shortest_path_prefers_cheaper_route():
    # a square of four regions around a centre point: two routes
    pts = {"O": (0.0, 0.0), "N": (0.0, 2.0), "E": (2.0, 0.0), "S": (0.0, -2.0), "W": (-2.0, 0.0)}
    t = Triangulation.from_triangles({k: (x + 0.5, y + 0.8) for k, (x, y) in pts.items()},
                                     [("O", "E", "N"), ("O", "N", "W"), ("O", "W", "S"), ("O", "S", "E")])
    g = TopoGraph(t, costs={frozenset("ON"): 5.0})
    s = g.region_of_point((0, 0))
    assert frozenset(g.regions[s]) == frozenset("OWS")
    cost, path = g.shortest_path(s, [i for i, r in enumerate(g.regions) if frozenset(r) == frozenset("OEN")])
    assert cost == 2.0
    assert frozenset(g.regions[path[1]]) == frozenset("OSE")


def test_metric_path_takes_the_shorter_of_two_routes_with_the_same_arcs():
    # four regions around O; the robot in OWS, the goal region OEN: through ONW
    # or through OSE, two arcs each; S is far, so the way through ONW is shorter
    pts = {"O": (0.0, 0.0), "N": (0.0, 2.0), "E": (2.0, 0.0), "S": (0.0, -4.0), "W": (-2.0, 0.0)}
    robot = (-0.6, -0.2)
    ego = {k: (x - robot[0], y - robot[1]) for k, (x, y) in pts.items()}
    t = Triangulation.from_triangles(ego, [("O", "E", "N"), ("O", "N", "W"), ("O", "W", "S"), ("O", "S", "E")])
    g = TopoGraph(t)
    s = g.region_of_point((0, 0))
    goal = [i for i, r in enumerate(g.regions) if frozenset(r) == frozenset("OEN")]
    cost, path = g.metric_path(s, goal, ego)
    assert [frozenset(g.regions[i]) for i in path] == [frozenset("OWS"), frozenset("ONW"), frozenset("OEN")]
    # two arcs of cost 1 plus the way through the midpoints of OW and ON
    way = math.dist((0, 0), ego_mid(ego, "O", "W")) + math.dist(ego_mid(ego, "O", "W"), ego_mid(ego, "O", "N"))
    assert cost == pytest.approx(2.0 + way)
    # the target's position adds the last leg; a blocked arc makes that way infinite
    cost_t, _ = g.metric_path(s, goal, ego, target=ego["E"])
    assert cost_t == pytest.approx(cost + math.dist(ego_mid(ego, "O", "N"), ego["E"]))
    gb = TopoGraph(t, blocked=[frozenset("ON"), frozenset("OE")])
    assert gb.metric_path(s, goal, ego)[0] == INF
    # the map's answer: E is also in OSE, next door across OS
    got = diverting_target(t, "E", metric=True)
    assert got["kind"] == "edge" and {got["left"], got["right"]} == {"O", "S"}
    assert _left_of_crossing(ego, ("O", "W", "S"), got["left"], got["right"])


def ego_mid(pos, a, b):
    return (0.5 * (pos[a][0] + pos[b][0]), 0.5 * (pos[a][1] + pos[b][1]))


def test_a_robot_that_just_crossed_an_edge_is_beyond_it_though_its_estimate_is_not():
    # two regions either side of the long edge A-B; the goal G beyond the far side.
    # The robot crossed A-B (from ABS towards ABG) but its estimate still puts it
    # 0.2 m on the near side: without `crossed` the map sends it back across A-B
    # the other way (the to and fro of a class-4 trial); with it, the robot is in ABG
    pts = {"A": (0.0, 0.0), "B": (4.0, 0.0), "S": (2.0, -2.0), "G": (2.0, 2.0)}
    robot = (2.0, -0.2)
    ego = {k: (x - robot[0], y - robot[1]) for k, (x, y) in pts.items()}
    t = Triangulation.from_triangles(ego, [("A", "B", "S"), ("A", "B", "G")])
    g = TopoGraph(t)
    from services.map_manager.topo import left_right, start_region

    near = g.region_of_point((0, 0))
    assert frozenset(g.regions[near]) == frozenset("ABS")
    # the edge as the map gave it for the way out of ABS: (left, right)
    left, right = left_right(g.regions[near], ("A", "B"), ego)
    beyond = start_region(g, ego, crossed=(left, right))
    assert frozenset(g.regions[beyond]) == frozenset("ABG")
    # the other way round (crossed from ABG into ABS): the point test stands
    assert start_region(g, ego, crossed=(right, left)) == near
    # far from the edge (the estimate is no longer in doubt), or an edge the map lacks: the point test
    assert start_region(g, ego, crossed=(left, right), margin=0.1) == near
    assert start_region(g, ego, crossed=("A", "Q")) == near
    # the target G is a corner of ABG: the map says head for it, not "cross A-B"
    assert diverting_target(t, "G", crossed=(left, right)) == {"kind": "landmark", "code": "G"}
    got = diverting_target(t, "G")
    assert got["kind"] == "edge" and {got["left"], got["right"]} == {"A", "B"}


def test_clear_way_is_blocked_by_a_known_wall_and_by_its_ends():
    from services.map_manager.topo import clear_way

    pos = {"A": (1.0, -1.0), "B": (1.0, 1.0), "G": (3.0, 0.0), "H": (1.5, 3.0)}
    wall = [frozenset("AB")]
    assert not clear_way(pos["G"], wall, pos)              # straight through the wall A-B
    assert clear_way(pos["G"], [], pos)                    # no wall known
    assert not clear_way((3.0, 3.4), wall, pos)            # past B's end by 0.3 m: within the margin
    assert clear_way((3.0, 3.4), wall, pos, margin=0.1)
    assert clear_way(pos["H"], wall, pos)                  # well past the end
    assert clear_way(pos["G"], [frozenset("AQ")], pos)     # a wall with an unlocated end is not judged


def test_a_shortcut_is_the_target_when_no_known_wall_is_in_the_way():
    from services.map_manager.mapcore import MapCore

    core = MapCore()
    core.pos = {1: (1.0, -1.0), 2: (1.0, 1.0), 7: (3.0, 0.0), 8: (1.5, 3.0)}
    core.blocked = {frozenset((1, 2))}
    assert not core.tri.tris  # no regions: the answer without a shortcut is a visible landmark or none
    assert core.diverting_target(8, shortcut=True) == {"kind": "landmark", "code": 8}
    assert core.diverting_target(7, shortcut=True) != {"kind": "landmark", "code": 7}  # the wall 1-2 is in the way


def test_an_unlocated_target_in_no_region_is_searched_for_from_the_nearest_or_the_farthest_landmark():
    from services.map_manager.topo import _visible_landmark

    pos = {1: (1.0, 0.0), 2: (4.0, 1.0), 3: (2.0, -2.0)}
    assert _visible_landmark(9, [1, 2, 3], pos) == {"kind": "landmark", "code": 1}
    assert _visible_landmark(9, [1, 2, 3], pos, explore="farthest") == {"kind": "landmark", "code": 2}
    # a located target: the landmark nearest to it, whichever the search
    pos[9] = (2.5, -2.5)
    assert _visible_landmark(9, [1, 2, 3], pos, explore="farthest") == {"kind": "landmark", "code": 3}
    from services.map_manager.mapcore import MapCore
    with pytest.raises(ValueError, match="explore"):
        MapCore({"explore": "widest"})


def test_the_metric_route_goes_round_the_shorter_end_of_a_known_wall():
    from services.map_manager.mapcore import MapCore

    core = MapCore({"route_bumps": True})
    # a wall 1-2 across the way to the target 7; its end at 2 (left) is nearer the straight way
    core.pos = {1: (1.5, -3.0), 2: (1.5, 0.8), 7: (4.0, 0.0), 8: (-1.0, 5.0)}
    core.blocked = {frozenset((1, 2))}
    got = core.diverting_target(7)
    assert got["kind"] == "direction" and got["heading"] > math.atan2(0.8, 1.5)  # left of landmark 2, round its end
    # the wall's other end nearer: round 1, to the right
    core.pos = {1: (1.5, -0.8), 2: (1.5, 3.0), 7: (4.0, 0.0), 8: (-1.0, 5.0)}
    got = core.diverting_target(7)
    assert got["kind"] == "direction" and got["heading"] < math.atan2(-0.8, 1.5)
    # bumped points that lengthen the wall past 1 (the arena's wall, say): round 2 again
    core.bumps = [(1.5, -1.3 - 0.5 * i) for i in range(6)]
    got = core.diverting_target(7)
    assert got["kind"] == "direction" and got["heading"] > math.atan2(3.0, 1.5)
    # without them as points, the same bumps in a row are a wall found by bumping (services/core/walls.py)
    core.p["route_bumps"], core.p["bump_walls"] = False, True
    got = core.diverting_target(7)
    assert got["kind"] == "direction" and got["heading"] > math.atan2(3.0, 1.5)
    core.p["bump_walls"] = False
    assert core.diverting_target(7)["heading"] < 0
    # a bump on the target's own box is not in the way
    core.p["route_bumps"] = True
    core.bumps = [(3.6, 0.0)]
    assert core.diverting_target(7)["heading"] < 0
    core.bumps = []
    # no wall in the way: the target itself; no wall known, or the target unlocated: the paper's route
    assert core.diverting_target(8) == {"kind": "landmark", "code": 8}
    core.blocked = set()
    assert core.diverting_target(7).get("reason") != "metric route"
    core.blocked = {frozenset((1, 2))}
    assert core.diverting_target(9).get("reason") != "metric route"
    # the paper's route
    core = MapCore({"route": "topological"})
    core.pos = {1: (1.5, -3.0), 2: (1.5, 0.8), 7: (4.0, 0.0), 8: (-1.0, 5.0)}
    core.blocked = {frozenset((1, 2))}
    assert core.diverting_target(7).get("reason") != "metric route"
    with pytest.raises(ValueError, match="route"):
        MapCore({"route": "straight"})


def test_a_wall_end_the_robot_was_blocked_at_is_closed_and_the_route_goes_round_the_other():
    from services.map_manager.mapcore import MapCore
    from services.map_manager.topo import clear_way

    core = MapCore()
    # a wall 1-2 across the way to the target 7, its end at 2 (left) nearer: the route goes round 2
    core.pos = {1: (1.5, -3.0), 2: (1.5, 0.8), 7: (4.0, 0.0), 8: (-1.0, 5.0)}
    core.blocked = {frozenset((1, 2))}
    assert core.diverting_target(7)["heading"] > 0
    # the robot went there and was blocked beside 2: with no bump past its box, nothing shows what is in the way
    core.pos = {1: (0.3, -3.6), 2: (0.3, 0.2), 7: (2.8, -0.6), 8: (-2.2, 4.4)}
    core.bumps = [(0.3, 0.4), (0.2, -0.5)]  # on 2's own box, on the wall
    core.diverting_target(7, blocked_way=True)
    assert core.closed == []
    # a bump past 2's end, 0.5 m off its box (a room wall there): 2's end closes
    core.bumps.append((0.3, 0.85))
    got = core.diverting_target(7, blocked_way=True)
    assert core.closed == [(2, 1)]
    assert got["kind"] == "direction" and got["heading"] < math.atan2(-3.6, 0.3)  # round 1, the other end
    # the closure stays, anchored to the landmarks, in later answers that say nothing of a block
    core.pos = {1: (1.5, -3.0), 2: (1.5, 0.8), 7: (4.0, 0.0), 8: (-1.0, 5.0)}
    assert core.diverting_target(7)["heading"] < 0
    (x1, y1, x2, y2), = core.closure_walls()
    assert (x1, y1) == (1.5, 0.8) and y2 > 6.0 and abs(x2 - 1.5) < 1e-9  # on along the line 1->2
    assert clear_way((4.0, 0.0), set(), core.pos, 0.5, core.closure_walls()) is True  # not across the straight way
    assert not clear_way((1.0, 3.0), set(), core.pos, 0.5, [(0.0, 1.0, 3.0, 1.0)])
    # blocked at the other end too: the robot must pass somewhere, the older closure opens
    core.pos = {1: (0.3, -0.2), 2: (0.3, 3.6), 7: (2.8, 0.6), 8: (-2.2, 8.2)}
    core.bumps = [(0.3, -0.85)]
    core.diverting_target(7, blocked_way=True)
    assert core.closed == [(1, 2)]


def test_no_end_is_closed_for_a_wall_just_reported_far_from_its_ends_or_with_closures_off():
    from services.map_manager.mapcore import MapCore

    core = MapCore()
    core.pos = {1: (0.3, -3.6), 2: (0.3, 0.2), 7: (2.8, -0.6)}
    core.blocked = {frozenset((1, 2))}
    core.bumps = [(0.3, 0.85), (0.5, -2.9), (0.5, 2.9)]  # past 2's end, past 1's and 2's in the next pose
    core.diverting_target(7, blocked_way=True)  # the wall is new with this request: a report, not a way that failed
    assert core.closed == []
    core.pos = {1: (0.5, -2.2), 2: (0.5, 2.2), 7: (3.0, 0.0)}  # blocked at the wall's middle, 2 m from each end
    core.diverting_target(7, blocked_way=True)
    assert core.closed == []
    core.pos = {1: (0.3, -3.6), 2: (0.3, 0.2), 7: (2.8, -0.6)}
    core.diverting_target(7)  # not blocked: nothing closes
    assert core.closed == []
    core.pos = {1: (0.3, -3.6), 2: (0.3, 0.2), 7: (2.8, -0.6)}
    core.diverting_target(2, blocked_way=True)  # the target's own box is never an end closed
    assert core.closed == []
    off = MapCore({"close_ends": False})
    off.pos, off.blocked, off.bumps = dict(core.pos), {frozenset((1, 2))}, list(core.bumps)
    off.diverting_target(7)
    off.diverting_target(7, blocked_way=True)
    assert off.closed == []


def test_an_end_where_another_wall_starts_is_never_closed():
    """A junction (walls 1-2 and 2-9 meet at 2): blocked beside 2 with a
    bump past it, the passage is the other wall's; carrying 1-2 on beyond 2
    would cut open floor."""
    from services.map_manager.mapcore import MapCore

    core = MapCore()
    core.pos = {1: (0.3, -3.6), 2: (0.3, 0.2), 7: (2.8, -0.6), 9: (1.8, 3.0)}
    core.blocked = {frozenset((1, 2)), frozenset((2, 9))}
    core.diverting_target(7)  # both walls known when this was answered
    core.bumps = [(0.3, 0.85)]
    core.diverting_target(7, blocked_way=True)
    assert core.closed == []
    core.blocked = {frozenset((1, 2))}  # without the second wall the same block closes 2's end
    core.diverting_target(7)
    core.diverting_target(7, blocked_way=True)
    assert core.closed == [(2, 1)]


def test_a_closed_end_stops_at_the_nearest_grown_box_on_its_line_and_bars_the_shortcut():
    from services.map_manager.mapcore import MapCore

    core = MapCore()
    # the wall 1-2 closed at 2; on along its line a small landmark 4 and, farther, a big one 3 whose grown box
    # reaches nearer than 4's: the continuation stops at 3's, whichever order the map lists them in
    for order in ((3, 4), (4, 3)):
        core.pos = {1: (0.0, -3.0), 2: (0.0, 1.0)}
        core.pos.update({c: {3: (0.0, 4.0), 4: (0.0, 3.6)}[c] for c in order})
        core.blocked, core.closed = {frozenset((1, 2))}, [(2, 1)]
        core.half_side = lambda c: {3: 1.0}.get(c, 0.1)
        (_, _, _, y2), = core.closure_walls()
        assert y2 == pytest.approx(4.0 - 1.0 - 0.45)
    # the shortcut to a target beyond the continuation is not taken: the map answers a way round 1
    core = MapCore()
    core.pos = {1: (1.5, -3.0), 2: (1.5, 0.8), 7: (3.0, 3.5)}
    core.blocked, core.closed = {frozenset((1, 2))}, [(2, 1)]
    assert core.diverting_target(7, shortcut=True)["kind"] == "direction"
    core.closed = []
    assert core.diverting_target(7, shortcut=True) == {"kind": "landmark", "code": 7}


def test_an_end_is_closed_only_with_the_robot_near_it_not_well_inside_the_wall():
    from services.map_manager.mapcore import MapCore

    core = MapCore({"close_reach": 3.0})
    # a long wall 1-2; the robot 1.2 m inside 2's end along the wall, 0.5 m beside it; a bump past 2
    core.pos = {1: (-0.5, -4.0), 2: (-0.5, 1.2), 7: (3.0, 0.0)}
    core.blocked, core.bumps = {frozenset((1, 2))}, [(-0.5, 1.85)]
    core.diverting_target(7)
    core.diverting_target(7, blocked_way=True)
    assert core.closed == []
    core.p["close_along"] = 1.5
    core.diverting_target(7, blocked_way=True)
    assert core.closed == [(2, 1)]
