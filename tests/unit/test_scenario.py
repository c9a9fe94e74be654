"""Scenario files: the shipped ones load and fit the paper; bad ones are refused clearly."""
from __future__ import annotations

import copy
import itertools
import json
import math
from pathlib import Path

import pytest
import yaml

from sim.scenario import (
    WALL_THICKNESS,
    Scenario,
    ScenarioError,
    convex_overlap,
    load_scenario,
    parse_scenario,
    segments_intersect,
    shipped_scenarios,
)

SHIPPED = shipped_scenarios()

BASE = {
    "name": "base",
    "class": 2,
    "arena": {"width": 8.0, "height": 6.5},
    "target": 21,
    "landmarks": [
        {"code": 21, "x": 6.8, "y": 3.25, "scale": 2.0, "label_z": 0.6},
        {"code": 5, "x": 3.0, "y": 5.0},
    ],
    "obstacles": [
        {"type": "box", "x": 4.0, "y": 2.0, "w": 0.4, "h": 0.4},
        {"type": "wall", "x1": 2.0, "y1": 1.0, "x2": 3.0, "y2": 1.0},
    ],
    "starts": [{"x": 1.0, "y": 3.25, "theta": 0}],
}


def write(tmp_path: Path, data, name="scn.yaml") -> Path:
    p = tmp_path / name
    p.write_text(data if isinstance(data, str) else yaml.safe_dump(data, sort_keys=False))
    return p


# --- the shipped files --------------------------------------------------------
def test_all_four_classes_are_shipped():
    classes = {load_scenario(p).class_ for p in SHIPPED}
    assert classes == {1, 2, 3, 4}
    names = {p.name for p in SHIPPED}
    assert {"class1_single.yaml", "class2_small_obstacles.yaml", "class3_landmarks.yaml",
            "class4_walls.yaml"} <= names


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.name)
def test_shipped_scenario_loads_and_fits_the_paper(path: Path):
    s = load_scenario(path)
    assert s.path == str(path)
    assert 40 <= s.arena.width * s.arena.height <= 60          # "about 50 m2"
    t = s.target_landmark
    assert t.scale == 2.0                                         # seen from 7-8 m
    assert len(s.starts) >= 3
    for st in s.starts:
        d = math.dist((st.x, st.y), (t.x, t.y))
        assert d <= 7.5, f"target {d:.1f} m from a start"
        bearing = math.degrees(math.atan2(t.y - st.y, t.x - st.x)) - st.theta
        bearing = (bearing + 180) % 360 - 180
        assert abs(bearing) <= 45, "target not in front of a start"
    regular = [lm for lm in s.landmarks if lm.code != s.target]
    if s.class_ in (1, 2):
        assert regular == []
    if s.class_ == 1:
        assert s.obstacles == []
    if s.class_ == 2:
        assert s.boxes and not s.walls
        # some box lies in the robot's corridor from a start to the target
        hit = False
        for st, b in itertools.product(s.starts, s.boxes):
            L = math.dist((st.x, st.y), (t.x, t.y))
            nx, ny = -(t.y - st.y) / L * 0.25, (t.x - st.x) / L * 0.25
            corridor = [(st.x + nx, st.y + ny), (t.x + nx, t.y + ny),
                        (t.x - nx, t.y - ny), (st.x - nx, st.y - ny)]
            hit |= convex_overlap(corridor, b.corners())
        assert hit
    if s.class_ == 3:
        assert len(regular) == 10 and s.obstacles == []
        assert 0.9 <= t.label_z <= 1.0
    if s.class_ == 4:
        assert len(regular) == 10 and len(s.walls) >= 2
        assert any(w.between for w in s.walls)
        for st in s.starts:   # the straight path to the target is blocked by a wall
            assert any(segments_intersect((st.x, st.y), (t.x, t.y), (w.x1, w.y1), (w.x2, w.y2))
                       for w in s.walls), f"start {st} has a free straight path"
    if regular:
        pts = [(lm.x, lm.y) for lm in s.landmarks]
        for a, b in itertools.combinations(pts, 2):
            assert math.dist(a, b) >= 1.2
        for lm in regular:     # a neighbour within the camera's 3 m
            assert min(math.dist((lm.x, lm.y), q) for q in pts if q != (lm.x, lm.y)) <= 3.0
        for a, b, c in itertools.combinations(pts, 3):   # no three in a line
            sides = sorted([math.dist(a, b), math.dist(b, c), math.dist(a, c)])
            if sides[2] > 3.5:
                continue
            x, y, z = sides
            smallest = math.degrees(math.acos((y * y + z * z - x * x) / (2 * y * z)))
            assert smallest >= 15, f"landmarks {a} {b} {c} nearly collinear"


def test_between_walls_resolve_along_the_segment_and_stop_short_of_the_boxes():
    s = load_scenario(next(p for p in SHIPPED if p.name == "class4_walls.yaml"))
    assert s.walls
    for w in s.walls:
        assert w.thickness == WALL_THICKNESS == 0.1
        assert w.between is not None
        a, b = (s.landmark(c) for c in w.between)
        for x, y in ((w.x1, w.y1), (w.x2, w.y2)):   # on the line a-b
            cross = (b.x - a.x) * (y - a.y) - (b.y - a.y) * (x - a.x)
            assert abs(cross) < 1e-9
        for lm in s.landmarks:
            assert not convex_overlap(w.corners(), lm.corners())
        gap = math.dist((a.x, a.y), (b.x, b.y)) - w.length
        assert 0 < gap < a.side + b.side + 0.3      # only a little short of the boxes


# --- the API -------------------------------------------------------------------
def test_parse_scenario_from_mapping_text_and_json(tmp_path):
    s = parse_scenario(BASE)
    assert isinstance(s, Scenario) and s.path == "<string>"
    assert s.landmark(5).scale == 1.0 and s.landmark(5).label_z == 0.30
    assert s.landmark(21).side == pytest.approx(0.6)
    with pytest.raises(KeyError):
        s.landmark(7)
    assert s.starts[0].yaw == 0.0
    assert [w.index for w in s.walls] == [1]
    assert len(s.boxes) == 1
    p = write(tmp_path, json.dumps(BASE), "scn.json")
    assert load_scenario(p).model_dump(by_alias=True) == s.model_dump(by_alias=True)
    text = yaml.safe_dump(BASE).replace("x: 1.0", "x: 1.0e0")
    assert parse_scenario(text).starts[0].x == 1.0


def test_theta_is_degrees():
    d = copy.deepcopy(BASE)
    d["starts"] = [{"x": 1.0, "y": 3.25, "theta": 90}, {"x": 1.0, "y": 1.5, "theta": -270},
                   {"x": 1.0, "y": 4.5, "theta": 180}]
    s = parse_scenario(d)
    assert s.starts[0].yaw == pytest.approx(math.pi / 2)
    assert s.starts[1].yaw == pytest.approx(math.pi / 2)
    assert s.starts[2].yaw == pytest.approx(math.pi)


# --- bad files -------------------------------------------------------------------
def _set(d, path, value):
    *head, last = path
    for k in head:
        d = d[k]
    if value is _DEL:
        del d[last]
    else:
        d[last] = value


_DEL = object()

BAD = [
    # (id, [(path, value)], key path in the message, words of the reason)
    ("unknown-top-key", [(("colour",), "red")], "colour", "unknown key"),
    ("unknown-landmark-key", [(("landmarks", 1, "size"), 3)], "landmarks[1].size", "unknown key"),
    ("code-too-big", [(("landmarks", 1, "code"), 31)], "landmarks[1].code", "less than or equal to 30"),
    ("code-zero", [(("landmarks", 1, "code"), 0)], "landmarks[1].code", "greater than or equal to 1"),
    ("code-string", [(("landmarks", 1, "code"), "five")], "landmarks[1].code", "valid integer"),
    ("code-float", [(("landmarks", 1, "code"), 5.5)], "landmarks[1].code", "valid integer"),
    ("code-bool", [(("landmarks", 1, "code"), True)], "landmarks[1].code", "valid integer"),
    ("duplicate-code", [(("landmarks", 1, "code"), 21)], "landmarks[1].code", "duplicate code 21"),
    ("target-not-landmark", [(("target",), 7)], "target", "not one of the landmarks"),
    ("target-missing", [(("target",), _DEL)], "target", "missing"),
    ("arena-zero", [(("arena", "width"), 0)], "arena.width", "greater than 0"),
    ("arena-negative", [(("arena", "height"), -2.0)], "arena.height", "greater than 0"),
    ("arena-key-missing", [(("arena", "height"), _DEL)], "arena.height", "missing"),
    ("arena-not-mapping", [(("arena",), [8, 6])], "arena", "mapping"),
    ("landmark-outside", [(("landmarks", 1, "x"), 7.9)], "landmarks[1]", "not inside"),
    ("landmark-overlap", [(("landmarks", 1, "x"), 6.5), (("landmarks", 1, "y"), 3.0)],
     "landmarks[1]", "overlaps landmark 21"),
    ("scale-zero", [(("landmarks", 1, "scale"), 0)], "landmarks[1].scale", "greater than 0"),
    ("label-z-negative", [(("landmarks", 1, "label_z"), -0.1)], "landmarks[1].label_z", "greater than 0"),
    ("x-nan", [(("landmarks", 1, "x"), float("nan"))], "landmarks[1].x", "finite"),
    ("landmarks-empty", [(("landmarks",), [])], "landmarks", "at least 1"),
    ("landmarks-not-list", [(("landmarks",), {"code": 21})], "landmarks", "list"),
    ("class-5", [(("class",), 5)], "class", "less than or equal to 4"),
    ("name-number", [(("name",), 3)], "name", "valid string"),
    ("starts-empty", [(("starts",), [])], "starts", "at least 1"),
    ("starts-missing", [(("starts",), _DEL)], "starts", "missing"),
    ("theta-string", [(("starts", 0, "theta"), "north")], "starts[0].theta", "valid number"),
    ("start-in-landmark", [(("starts", 0, "x"), 6.4)], "starts[0]", "overlaps landmark 21"),
    ("start-in-box", [(("starts", 0), {"x": 3.8, "y": 2.0, "theta": 0})], "starts[0]",
     "overlaps obstacles[0] (box)"),
    ("start-in-wall", [(("starts", 0), {"x": 2.5, "y": 1.1, "theta": 30})], "starts[0]",
     "overlaps obstacles[1] (wall)"),
    ("start-outside", [(("starts", 0, "x"), 0.1)], "starts[0]", "not inside the arena"),
    ("obstacle-no-type", [(("obstacles", 0, "type"), _DEL)], "obstacles[0]", "needs 'type'"),
    ("obstacle-bad-type", [(("obstacles", 0, "type"), "circle")], "obstacles[0]", "unknown obstacle type"),
    ("box-negative-w", [(("obstacles", 0, "w"), -0.4)], "obstacles[0].w", "greater than 0"),
    ("box-missing-h", [(("obstacles", 0, "h"), _DEL)], "obstacles[0].h", "missing"),
    ("box-unknown-key", [(("obstacles", 0, "radius"), 1)], "obstacles[0].radius", "unknown key"),
    ("box-outside", [(("obstacles", 0, "x"), 7.9)], "obstacles[0]", "not inside the arena"),
    ("box-on-landmark", [(("obstacles", 0, "x"), 3.0), (("obstacles", 0, "y"), 4.8)],
     "obstacles[0]", "overlaps landmark 5"),
    ("wall-both-forms", [(("obstacles", 1, "between"), [21, 5])], "obstacles[1]", "not both"),
    ("wall-incomplete", [(("obstacles", 1, "y2"), _DEL)], "obstacles[1]", "missing y2"),
    ("wall-outside", [(("obstacles", 1, "x2"), 9.0)], "obstacles[1]", "outside the arena"),
    ("wall-height-zero", [(("obstacles", 1, "height"), 0)], "obstacles[1].height", "greater than 0"),
    ("between-unknown-code", [(("obstacles", 1), {"type": "wall", "between": [21, 9]})],
     "obstacles[1].between[1]", "no landmark with code 9"),
    ("between-same-code", [(("obstacles", 1), {"type": "wall", "between": [5, 5]})],
     "obstacles[1].between", "itself"),
    ("between-three-codes", [(("obstacles", 1), {"type": "wall", "between": [5, 21, 5]})],
     "obstacles[1].between", "at most 2"),
]


@pytest.mark.parametrize("edits,key,reason", [b[1:] for b in BAD], ids=[b[0] for b in BAD])
def test_bad_file_names_file_key_and_reason(tmp_path, edits, key, reason):
    d = copy.deepcopy(BASE)
    for path, value in edits:
        _set(d, path, value)
    p = write(tmp_path, d, "bad_scenario.yaml")
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert str(p) in msg
    lines = [ln for ln in msg.splitlines() if f": {key}: " in ln]
    assert lines, f"no problem with key path {key!r} in:\n{msg}"
    assert any(reason in ln for ln in lines), f"{reason!r} not in:\n{msg}"
    assert ei.value.source == str(p)


def test_base_is_valid():
    parse_scenario(BASE)


def test_error_gives_the_line_of_the_bad_key(tmp_path):
    text = (
        "name: lines\n"
        "arena: {width: 8, height: 6.5}\n"
        "target: 21\n"
        "landmarks:\n"
        "  - {code: 21, x: 6.8, y: 3.25, scale: 2}\n"
        "  - code: 44\n"
        "    x: 3\n"
        "    y: 3\n"
        "starts:\n"
        "  - {x: 1, y: 1, theta: 0}\n"
    )
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    assert f"{p}:6: landmarks[1].code:" in str(ei.value)


@pytest.mark.parametrize("text,line,words", [
    ("name: x\narena: {width: 8, height: 6\ntarget: 1\n", 3, "YAML syntax error"),
    ("name: x\n  bad indent: [\n", 2, "YAML syntax error"),
    ("name: x\ntarget: 1\ntarget: 2\n", 3, "duplicate key 'target'"),
    ("\t- tab\n", 1, "YAML syntax error"),
], ids=["unclosed-flow", "bad-indent", "duplicate-key", "tab"])
def test_yaml_syntax_error_names_file_and_line(tmp_path, text, line, words):
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    msg = str(ei.value)
    assert msg.startswith(f"{p}:{line}:"), msg
    assert words in msg


@pytest.mark.parametrize("text,words", [
    ("", "empty"), ("# only a comment\n", "empty"), ("- 1\n- 2\n", "mapping"), ("42\n", "mapping"),
])
def test_not_a_mapping(tmp_path, text, words):
    p = write(tmp_path, text)
    with pytest.raises(ScenarioError, match=words) as ei:
        load_scenario(p)
    assert str(p) in str(ei.value)


def test_missing_file_names_it(tmp_path):
    p = tmp_path / "nowhere.yaml"
    with pytest.raises(ScenarioError, match="cannot read") as ei:
        load_scenario(p)
    assert str(p) in str(ei.value)


def test_all_problems_are_reported_together(tmp_path):
    d = copy.deepcopy(BASE)
    d["landmarks"][1]["code"] = 40
    d["arena"]["width"] = -1
    d["extra"] = 1
    p = write(tmp_path, d)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    keys = {k for k, _, _ in ei.value.problems}
    assert {"landmarks[1].code", "arena.width", "extra"} <= keys
