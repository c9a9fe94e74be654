"""Scenario generation (sim/generate.py) and the shortest free path (sim/freespace.py).

Pure and fast: no trial runs here.
"""
from __future__ import annotations

import math
from collections import Counter

import pytest
from shapely.geometry import LineString, Point, Polygon

from schemas import label as L
from sim.freespace import (
    BUFFER_EXCESS,
    ROBOT_RADIUS_M,
    SUCCESS_DISTANCE_M,
    free_space,
    obstacle_footprints,
    optimal_path,
    optimal_path_m,
)
from sim.generate import (
    GenerationError,
    GenOptions,
    feasibility,
    generate,
    generate_one,
    to_yaml,
    write_scenarios,
)
from sim.scenario import (
    load_scenario,
    parse_scenario,
    segments_intersect,
    shipped_scenarios,
)

N = 12   # scenarios per class in the sweeping tests


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """N scenarios of each class, written and read back."""
    out = {}
    for cls in (1, 2, 3, 4):
        data = generate(cls, N, seed=11)
        paths = write_scenarios(data, tmp_path_factory.mktemp(f"class{cls}"))
        out[cls] = (data, [load_scenario(p) for p in paths])
    return out


# --- determinism -----------------------------------------------------------------------
@pytest.mark.parametrize("cls", [1, 2, 3, 4])
def test_same_arguments_same_scenarios_and_files(cls, tmp_path):
    a, b = generate(cls, 4, seed=5), generate(cls, 4, seed=5)
    assert a == b
    pa = write_scenarios(a, tmp_path / "a")
    pb = write_scenarios(b, tmp_path / "b")
    assert [p.name for p in pa] == [p.name for p in pb]
    assert [p.read_bytes() for p in pa] == [p.read_bytes() for p in pb]
    assert generate(cls, 2, seed=5) == a[:2]                  # scenario i depends on (cls, seed, i) only
    assert generate(cls, 4, seed=6) != a
    assert len({d["name"] for d in a}) == 4


def test_options_change_the_scenarios():
    a = generate(3, 2, seed=1)
    b = generate(3, 2, seed=1, options=GenOptions(landmarks=(6, 6)))
    assert a != b


# --- every scenario loads, fits the options and is feasible ------------------------------
@pytest.mark.parametrize("cls", [1, 2, 3, 4])
def test_generated_files_load_and_respect_the_options(generated, cls):
    opt = GenOptions()
    data, scns = generated[cls]
    assert len(scns) == N
    for d, s in zip(data, scns):
        assert s.name == d["name"] and s.class_ == cls
        assert s.model_dump() == parse_scenario(d).model_dump()
        assert opt.arena_width[0] <= s.arena.width <= opt.arena_width[1]
        assert opt.arena_height[0] <= s.arena.height <= opt.arena_height[1]
        codes = [lm.code for lm in s.landmarks]
        assert len(codes) == len(set(codes)) and all(L.valid_code(c) for c in codes)
        t = s.target_landmark
        assert t.scale in opt.target_scales
        assert max(opt.target_label_z[0], L.SHEET_H_M * t.scale / 2) - 1e-9 <= t.label_z <= opt.target_label_z[1]
        for lm in s.landmarks:
            if lm.code != s.target:
                assert lm.scale in opt.landmark_scales
                assert lm.label_z == pytest.approx(L.DEFAULT_LABEL_Z * lm.scale)
        assert opt.starts[0] <= len(s.starts) <= opt.starts[1]
        for i, st in enumerate(s.starts):
            assert -180 <= st.theta <= 180
            assert math.dist((st.x, st.y), (t.x, t.y)) >= opt.min_start_distance
            assert math.dist((st.x, st.y), (s.starts[0].x, s.starts[0].y)) <= opt.start_spread + 1e-9
            for other in s.starts[:i]:
                assert math.dist((st.x, st.y), (other.x, other.y)) >= opt.min_start_gap
        others = len(s.landmarks) - 1
        if cls in (1, 2):
            assert others == 0
        else:
            assert opt.landmarks[0] <= others <= opt.landmarks[1]
        if cls in (1, 3):
            assert s.obstacles == []
        if cls == 2:
            assert opt.boxes[0] <= len(s.boxes) <= opt.boxes[1] and not s.walls
        if cls == 4:
            assert opt.walls[0] <= len(s.walls) <= opt.walls[1] and not s.boxes


@pytest.mark.parametrize("cls", [1, 2, 3, 4])
def test_generated_scenarios_are_feasible_from_every_start(generated, cls):
    opt = GenOptions()
    for s in generated[cls][1]:
        lengths = feasibility(s, opt.feasibility_margin)
        assert all(math.isfinite(x) for x in lengths), s.name
        for i in range(len(s.starts)):
            L_, pts = optimal_path(s, i)
            assert math.isfinite(L_) and L_ > 0
            _check_path(s, pts, L_)


def _check_path(s, pts, length, radius=ROBOT_RADIUS_M):
    """The polyline starts at the start, ends in the success region, has the
    given length and keeps the robot's disc off every shape."""
    assert len(pts) >= 2
    seg = LineString(pts)
    assert seg.length == pytest.approx(length, abs=1e-6)
    tgt = Polygon(s.target_landmark.corners())
    assert tgt.distance(Point(pts[-1])) <= SUCCESS_DISTANCE_M + 1e-6
    for poly in obstacle_footprints(s):
        assert seg.distance(poly) >= radius - 1e-6
    x0, y0, x1, y1 = seg.bounds
    assert x0 >= radius - 1e-6 and y0 >= radius - 1e-6
    assert x1 <= s.arena.width - radius + 1e-6 and y1 <= s.arena.height - radius + 1e-6


def test_class1_is_the_target_alone(generated):
    for s in generated[1][1]:
        assert len(s.landmarks) == 1 and s.obstacles == []
        for i, st in enumerate(s.starts):
            # nothing in the way: the straight line to the success region (within the polygon's chords)
            straight = Polygon(s.target_landmark.corners()).distance(Point(st.x, st.y)) - SUCCESS_DISTANCE_M
            assert optimal_path_m(s, i) == pytest.approx(straight, abs=2e-3)


def test_class2_boxes_near_the_lines_with_clusters_and_spacing(generated):
    opt = GenOptions()
    near_pairs = 0
    sizes = []
    for s in generated[2][1]:
        t = s.target_landmark
        lines = [LineString([(st.x, st.y), (t.x, t.y)]) for st in s.starts]
        polys = []
        for b in s.boxes:
            assert opt.box_size[0] <= b.w <= opt.box_size[1] and opt.box_size[0] <= b.h <= opt.box_size[1]
            assert min(ln.distance(Point(b.x, b.y)) for ln in lines) <= opt.box_line_offset + 1e-9
            p = Polygon(b.corners())
            assert p.distance(Polygon(t.corners())) >= opt.box_target_gap - 1e-9
            for q in polys:
                assert p.distance(q) >= opt.cluster_gap[0] - 1e-9               # never touching
                near_pairs += p.distance(q) <= opt.cluster_gap[1] + 1e-9
            polys.append(p)
            sizes.append(b.w)
    assert near_pairs > 0                                                      # clusters happen
    assert sum(len(s.boxes) for s in generated[2][1]) > 2 * N                  # and so do boxes


def test_class2_boxes_reach_the_top_of_their_range():
    counts = Counter(len(parse_scenario(d).boxes) for d in generate(2, 30, seed=2))
    assert max(counts) >= 8 and min(counts) <= 2


def test_class4_walls_cross_the_straight_paths(generated):
    for s in generated[4][1]:
        t = s.target_landmark
        paths = [((st.x, st.y), (t.x, t.y)) for st in s.starts]
        crossed = [False] * len(paths)
        for w in s.walls:
            assert w.between is not None and s.target not in w.between
            hits = [segments_intersect((w.x1, w.y1), (w.x2, w.y2), a, b) for a, b in paths]
            assert any(hits), f"{s.name}: wall {w.between} crosses no start's straight path"
            crossed = [c or h for c, h in zip(crossed, hits)]
        assert all(crossed), f"{s.name}: a start's straight path is crossed by no wall"
        for i, st in enumerate(s.starts):      # so the way round is longer than the straight line
            straight = Polygon(t.corners()).distance(Point(st.x, st.y)) - SUCCESS_DISTANCE_M
            assert optimal_path_m(s, i) > straight + 1e-3


def test_class3_and_4_landmark_spacing(generated):
    opt = GenOptions()
    for cls in (3, 4):
        for s in generated[cls][1]:
            for i, a in enumerate(s.landmarks):
                for b in s.landmarks[:i]:
                    assert math.dist((a.x, a.y), (b.x, b.y)) >= opt.landmark_min_distance - 1e-9


def test_custom_options_are_respected():
    opt = GenOptions(arena_width=(7.0, 7.0), arena_height=(9.0, 9.0), landmarks=(9, 9), walls=(2, 2),
                     starts=(2, 2), start_heading=(-10.0, 10.0), target_scales=(2.0,),
                     target_label_z=(0.5, 0.5), landmark_scales=(1.0,), landmark_label_z=(0.25, 0.35))
    for d in generate(4, 5, seed=3, options=opt):
        s = parse_scenario(d)
        assert (s.arena.width, s.arena.height) == (7.0, 9.0)
        assert len(s.landmarks) == 10 and len(s.walls) == 2 and len(s.starts) == 2
        assert all(-10 <= st.theta <= 10 for st in s.starts)
        assert s.target_landmark.scale == 2.0 and s.target_landmark.label_z == 0.5
        assert all(0.25 <= lm.label_z <= 0.35 for lm in s.landmarks if lm.code != s.target)
        assert all(math.isfinite(x) for x in feasibility(s))


def test_bad_options_and_impossible_requests():
    with pytest.raises(ValueError):
        GenOptions(arena_width=(8.0, 6.0))
    with pytest.raises(ValueError):
        GenOptions(landmarks=(6, 40))                 # only 30 codes
    with pytest.raises(ValueError):
        GenOptions(cluster_prob=1.5)
    with pytest.raises(ValueError):
        generate(5, 1, seed=0)
    with pytest.raises(ValueError):
        generate(1, 1, seed=-1)
    opt = GenOptions(arena_width=(4.0, 4.0), arena_height=(4.0, 4.0), min_start_distance=8.0, max_tries=5)
    with pytest.raises(GenerationError, match="no acceptable layout in 5 tries.*no room for the starts"):
        generate_one(1, 0, 0, opt)
    report = Counter()
    generate_one(4, 0, 0, report=report)
    assert report["tries"] >= 1


def test_yaml_round_trip_keeps_every_value(tmp_path):
    d = generate(4, 1, seed=9)[0]
    text = to_yaml(d, "a comment\nover two lines")
    assert text.startswith("# a comment\n# over two lines\n")
    p = tmp_path / "x.yaml"
    p.write_text(text)
    assert load_scenario(p).model_dump() == parse_scenario(d).model_dump()


# --- optimal_path_m on cases worked out by hand -------------------------------------------
def _scn(obstacles=(), landmarks=(), start=(2.0, 3.5), target=(8.0, 3.5), arena=(10.0, 7.0), scale=1.0):
    return parse_scenario({
        "name": "hand", "class": 4, "arena": {"width": arena[0], "height": arena[1]}, "target": 21,
        "landmarks": [{"code": 21, "x": target[0], "y": target[1], "scale": scale}, *landmarks],
        "obstacles": list(obstacles),
        "starts": [{"x": start[0], "y": start[1], "theta": 0.0}] if isinstance(start[0], float)
        else [{"x": x, "y": y, "theta": 0.0} for x, y in start],
    })


def test_straight_line_when_nothing_is_in_the_way():
    # the box's face is at x = 7.85, the success region's at 7.25: 5.25 m from x = 2
    assert optimal_path_m(_scn(), 0) == pytest.approx(5.25, abs=1e-9)
    L_, pts = optimal_path(_scn(), 0)
    assert pts == [(2.0, 3.5), pytest.approx((7.25, 3.5))]
    # from below and to the left the nearest point of the box is its corner (7.85, 3.35)
    s = _scn(start=(2.0, 1.0))
    assert optimal_path_m(s, 0) == pytest.approx(math.hypot(5.85, 2.35) - 0.6, abs=1e-3)
    # a scale-2 target: face at 7.7
    assert optimal_path_m(_scn(scale=2.0), 0) == pytest.approx(8.0 - 0.3 - 0.6 - 2.0, abs=1e-9)


def test_a_landmark_beside_the_line_is_no_obstacle():
    s = _scn(landmarks=[{"code": 5, "x": 5.0, "y": 3.5 + 0.15 + ROBOT_RADIUS_M * (1 + BUFFER_EXCESS) + 0.01}])
    assert optimal_path_m(s, 0) == pytest.approx(5.25, abs=1e-9)


def test_start_already_at_the_target_costs_nothing():
    s = _scn(start=(7.4, 3.5))
    assert optimal_path_m(s, 0) == 0.0


def test_start_too_near_a_wall_for_the_disc_steps_out_first():
    # the square fits 0.30 m from the arena wall at heading 0, the disc does not:
    # it first steps out to x = d, then goes straight, 6.95 m in all
    s = _scn(start=(0.3, 3.5))
    assert optimal_path_m(s, 0) == pytest.approx(7.25 - 0.3, abs=1e-9)


def _around_the_wall_top(S, C1, C2, K, rho):
    """Shortest path from S over a thin wall whose top corners are C1, C2
    (grown into discs of radius rho), to the disc of radius 0.6 round the
    target box's corner K: tangent, arc, the wall's top, arc, tangent."""
    def tangent(P, C):
        return math.sqrt(math.dist(P, C) ** 2 - rho ** 2)
    d1, d2 = math.dist(S, C1), math.dist(K, C2)
    a1 = math.atan2(C1[1] - S[1], C1[0] - S[0]) + math.asin(rho / d1)        # heading onto the first disc
    a2 = math.atan2(K[1] - C2[1], K[0] - C2[0]) - math.asin(rho / d2)        # heading off the second
    return tangent(S, C1) + rho * a1 + (C2[0] - C1[0]) + rho * (-a2) + tangent(K, C2) - 0.6


def test_a_wall_forces_the_detour_worked_out_by_hand():
    # a 0.10 m thick wall at x = 5 from y = 1.0 to 4.5; start (2, 3), target box
    # [7.85, 8.15] x [2.85, 3.15]: over the top is shorter than under the bottom
    wall = {"type": "wall", "x1": 5.0, "y1": 1.0, "x2": 5.0, "y2": 4.5}
    s = _scn(obstacles=[wall], start=(2.0, 3.0), target=(8.0, 3.0))
    S, C1, C2, K = (2.0, 3.0), (4.95, 4.5), (5.05, 4.5), (7.85, 3.15)
    got, pts = optimal_path(s, 0)
    lo = _around_the_wall_top(S, C1, C2, K, ROBOT_RADIUS_M)
    hi = _around_the_wall_top(S, C1, C2, K, ROBOT_RADIUS_M * (1 + BUFFER_EXCESS))
    assert lo - 1e-6 <= got <= hi + 1e-3                 # the grown polygon lies between the two discs
    assert hi - lo < 0.06
    assert all(y > 4.5 for _, y in pts[1:-1])            # round the top end
    _check_path(s, pts, got)
    # a point robot only has to pass the wall's two top corners
    thin, pts = optimal_path(s, 0, radius=1e-4)
    by_hand = math.dist(S, C1) + 0.1 + math.dist(C2, K) - 0.6
    assert thin == pytest.approx(by_hand, abs=2e-3)
    for corner in (C1, C2):                              # (each corner is a few vertices of its tiny arc)
        assert min(math.dist(p, corner) for p in pts) < 1e-3


def test_a_box_on_the_line_goes_round_its_nearer_side():
    # a 0.4 m box at (5, 3.6) on the line y = 3.5: a point robot passes its lower corners
    box = {"type": "box", "x": 5.0, "y": 3.6, "w": 0.4, "h": 0.4}
    s = _scn(obstacles=[box])
    thin = optimal_path_m(s, 0, radius=1e-4)
    by_hand = math.dist((2.0, 3.5), (4.8, 3.4)) + 0.4 + (7.25 - 5.2)     # then level to the face's region
    assert thin == pytest.approx(by_hand, abs=2e-3)
    real, pts = optimal_path(s, 0)
    assert real > 5.25
    assert all(y < 3.5 for _, y in pts[1:-1])
    _check_path(s, pts, real)


def test_a_wall_from_floor_to_ceiling_is_infeasible():
    wall = {"type": "wall", "x1": 5.0, "y1": 0.0, "x2": 5.0, "y2": 7.0}
    s = _scn(obstacles=[wall])
    assert optimal_path_m(s, 0) == math.inf
    assert optimal_path(s, 0) == (math.inf, [])
    assert feasibility(s) == [math.inf]


def test_a_gap_narrower_than_the_footprint_is_closed_and_a_wide_one_open():
    def two_walls(gap):
        lo, hi = 3.5 - gap / 2, 3.5 + gap / 2
        return [{"type": "wall", "x1": 5.0, "y1": 0.0, "x2": 5.0, "y2": lo},
                {"type": "wall", "x1": 5.0, "y1": hi, "x2": 5.0, "y2": 7.0}]
    assert optimal_path_m(_scn(obstacles=two_walls(0.6)), 0) == math.inf        # the square at 0 deg fits, not at 45
    wide = optimal_path_m(_scn(obstacles=two_walls(2 * ROBOT_RADIUS_M * (1 + BUFFER_EXCESS) + 0.02)), 0)
    assert wide == pytest.approx(5.25, abs=1e-9)


def test_target_boxed_in_by_walls_is_infeasible():
    walls = [{"type": "wall", "x1": x1, "y1": y1, "x2": x2, "y2": y2}
             for x1, y1, x2, y2 in ((7.0, 2.5, 9.0, 2.5), (7.0, 4.5, 9.0, 4.5), (7.0, 2.5, 7.0, 4.5),
                                    (9.0, 2.5, 9.0, 4.5))]
    assert optimal_path_m(_scn(obstacles=walls), 0) == math.inf


def test_each_start_and_the_shipped_scenarios():
    for p in shipped_scenarios():
        s = load_scenario(p)
        fs = free_space(s)
        assert free_space(s) is fs                                   # cached on the content
        for i in range(len(s.starts)):
            L_, pts = optimal_path(s, i)
            assert math.isfinite(L_), f"{p.name} start {i}"
            _check_path(s, pts, L_)
            t = s.target_landmark
            straight = Polygon(t.corners()).distance(Point(s.starts[i].x, s.starts[i].y)) - SUCCESS_DISTANCE_M
            assert L_ >= straight - 1e-3


def test_classes_1_and_2_keep_the_target_in_sight_from_every_start():
    """The paper's classes 1-2 start with the double-size target within its 8 m range."""
    opt = GenOptions(arena_width=(11.5, 12.0), arena_height=(11.5, 12.0))
    for cls in (1, 2):
        for data in generate(cls, 6, seed=3, options=opt):
            t = next(lm for lm in data["landmarks"] if lm["code"] == data["target"])
            for st in data["starts"]:
                assert math.dist((st["x"], st["y"]), (t["x"], t["y"])) <= opt.max_sighted_distance + 1e-9
    far = GenOptions(arena_width=(11.5, 12.0), arena_height=(11.5, 12.0), max_sighted_distance=None)
    dists = [math.dist((st["x"], st["y"]), (t["x"], t["y"]))
             for data in generate(1, 12, seed=3, options=far)
             for t in [next(lm for lm in data["landmarks"] if lm["code"] == data["target"])] for st in data["starts"]]
    assert max(dists) > 7.5  # the limit is what keeps them in sight
