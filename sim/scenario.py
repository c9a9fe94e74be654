"""Scenario files: the arena, landmarks, invisible obstacles and start poses.

A scenario is a YAML (or JSON) mapping in exactly this format (metres, theta in
degrees, origin at the arena's lower-left corner, x right, y up)::

    name: str
    class: int          # optional, 1 to 4: the paper's scenario class
    arena: {width: float, height: float}      # bounded by walls the camera does not see
    target: int                               # code of the target landmark
    landmarks:                                # boxes 0.30 x 0.30 x 0.40 m (times scale)
      - {code: int, x: float, y: float, scale: float = 1.0, label_z: float = 0.30}
    obstacles:                                # optional; invisible, found by bumping
      - {type: box, x: float, y: float, w: float, h: float, height: float = 0.2}
      - {type: wall, x1: float, y1: float, x2: float, y2: float, height: float = 0.2}
      - {type: wall, between: [code, code], height: float = 0.2}
    starts:                                   # one or more
      - {x: float, y: float, theta: float}

Every problem (unknown key, wrong type, value out of range, inconsistency
between entries) raises :class:`ScenarioError`, whose message names the file,
the line where known, the key path (``landmarks[2].code``) and the reason.

Files are read safely (``services/runtime/files.py``): at most 1 MiB, YAML
without aliases, at most 20,000 nodes nested at most 32 deep, and at most
30 landmarks (one per code), 200 obstacles and 50 starts, so that any file,
however made, is answered within a second.

Only the simulator may read a scenario: it is the ground truth.
"""
from __future__ import annotations

from services.runtime import files
from services.runtime.errors import QnavError

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Iterable, Literal, Sequence, Union

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    model_validator,
)

# --- physical constants of the paper's set-up (sections 6.1 and 6.2) ---------
LANDMARK_SIDE = 0.30        # m, box footprint side at scale 1
LANDMARK_HEIGHT = 0.40      # m, box height at scale 1
WALL_THICKNESS = 0.10       # m, wall obstacles
ROBOT_LENGTH = 0.50         # m, Pioneer 2 AT, along its x (forward) axis
ROBOT_WIDTH = 0.50          # m
ROBOT_HEIGHT = 0.26         # m
MIN_CODE, MAX_CODE = 1, 30  # codes 0 and 31 are not used (section 6.2)
# A wall ``between`` two landmarks stops this far beyond each box's corner
# radius, so it never touches the boxes (the gap left is far narrower than
# the robot).
BETWEEN_CLEARANCE = 0.02    # m
MAX_OBSTACLES = 200         # the checks below compare every start with every obstacle and landmark
MAX_STARTS = 50

Point = tuple[float, float]


class ScenarioError(QnavError, ValueError):
    """A scenario file is unreadable or invalid.

    ``problems`` lists ``(key_path, reason, line)`` tuples (line is 1-based or
    None); ``str(err)`` has one ``file:line: key.path: reason`` line each.
    """

    def __init__(self, source: str, problems: Sequence[tuple[str, str, int | None]]):
        self.source = str(source)
        self.problems = list(problems)
        lines = []
        for key, reason, line in self.problems:
            where = f"{self.source}:{line}" if line else self.source
            lines.append(f"{where}: {key}: {reason}" if key else f"{where}: {reason}")
        super().__init__("\n".join(lines))


# --- models -----------------------------------------------------------------
class _Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False, frozen=True)


class Arena(_Strict):
    width: float = Field(gt=0, le=1000)
    height: float = Field(gt=0, le=1000)


class Landmark(_Strict):
    code: int = Field(ge=MIN_CODE, le=MAX_CODE)
    x: float
    y: float
    scale: float = Field(default=1.0, gt=0, le=5)
    label_z: float = Field(default=0.30, gt=0, le=3.0)  # height of the label's centre

    @property
    def side(self) -> float:
        """Footprint side of the box, metres."""
        return LANDMARK_SIDE * self.scale

    @property
    def box_height(self) -> float:
        return LANDMARK_HEIGHT * self.scale

    def corners(self) -> list[Point]:
        """Footprint corners, counter-clockwise from lower-left."""
        return _rect(self.x, self.y, self.side, self.side)


class BoxObstacle(_Strict):
    type: Literal["box"]
    x: float                       # centre
    y: float
    w: float = Field(gt=0, le=100)  # extent along x
    h: float = Field(gt=0, le=100)  # extent along y
    height: float = Field(default=0.2, gt=0, le=5)

    def corners(self) -> list[Point]:
        return _rect(self.x, self.y, self.w, self.h)


class WallObstacle(_Strict):
    type: Literal["wall"]
    x1: float | None = None
    y1: float | None = None
    x2: float | None = None
    y2: float | None = None
    between: list[int] | None = Field(default=None, min_length=2, max_length=2)
    height: float = Field(default=0.2, gt=0, le=5)

    @model_validator(mode="after")
    def _one_form(self) -> "WallObstacle":
        coords = [self.x1, self.y1, self.x2, self.y2]
        given = [c is not None for c in coords]
        if self.between is not None:
            if any(given):
                raise ValueError("give either x1, y1, x2, y2 or between, not both")
        elif not all(given):
            missing = [n for n, g in zip(("x1", "y1", "x2", "y2"), given) if not g]
            raise ValueError(
                "a wall needs x1, y1, x2, y2 or between: [code, code]"
                + (f" (missing {', '.join(missing)})" if any(given) else "")
            )
        return self


Obstacle = Annotated[Union[BoxObstacle, WallObstacle], Field(discriminator="type")]


class Start(_Strict):
    x: float
    y: float
    theta: float = Field(ge=-720, le=720)  # degrees, CCW from +x

    @property
    def yaw(self) -> float:
        """Heading in radians, in (-pi, pi]."""
        return _wrap(math.radians(self.theta))

    @property
    def pose(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.yaw)


@dataclass(frozen=True)
class WallSegment:
    """A wall obstacle resolved to coordinates (``between`` included)."""

    x1: float
    y1: float
    x2: float
    y2: float
    height: float
    thickness: float = WALL_THICKNESS
    index: int = -1                          # position in ``obstacles``
    between: tuple[int, int] | None = None   # landmark codes, if given so

    @property
    def length(self) -> float:
        return math.hypot(self.x2 - self.x1, self.y2 - self.y1)

    def corners(self) -> list[Point]:
        """The wall's footprint: a rectangle ``thickness`` wide along the segment."""
        return _segment_rect((self.x1, self.y1), (self.x2, self.y2), self.thickness)


class Scenario(_Strict):
    name: str = Field(min_length=1, max_length=128)
    class_: int | None = Field(default=None, alias="class", ge=1, le=4)
    arena: Arena
    target: int = Field(ge=MIN_CODE, le=MAX_CODE)
    landmarks: list[Landmark] = Field(min_length=1, max_length=MAX_CODE - MIN_CODE + 1)
    obstacles: list[Obstacle] = Field(default_factory=list, max_length=MAX_OBSTACLES)
    starts: list[Start] = Field(min_length=1, max_length=MAX_STARTS)

    _path: str = PrivateAttr(default="<string>")
    _walls: tuple[WallSegment, ...] = PrivateAttr(default=())

    @property
    def path(self) -> str:
        """Where the scenario came from (file path, or ``<string>``)."""
        return self._path

    @property
    def scenario_class(self) -> int | None:
        return self.class_

    def landmark(self, code: int) -> Landmark:
        for lm in self.landmarks:
            if lm.code == code:
                return lm
        raise KeyError(f"no landmark with code {code} in {self._path}")

    @property
    def target_landmark(self) -> Landmark:
        return self.landmark(self.target)

    @property
    def walls(self) -> tuple[WallSegment, ...]:
        """Wall obstacles with ``between`` resolved to coordinates."""
        return self._walls

    @property
    def boxes(self) -> list[BoxObstacle]:
        return [o for o in self.obstacles if isinstance(o, BoxObstacle)]

    def arena_walls(self) -> list[WallSegment]:
        """The four boundary walls (inside faces on the arena's edges)."""
        w, h, t = self.arena.width, self.arena.height, WALL_THICKNESS
        o = t / 2
        return [
            WallSegment(-t, -o, w + t, -o, 0.5, t),
            WallSegment(-t, h + o, w + t, h + o, 0.5, t),
            WallSegment(-o, -t, -o, h + t, 0.5, t),
            WallSegment(w + o, -t, w + o, h + t, 0.5, t),
        ]


# --- geometry ---------------------------------------------------------------
def _wrap(a: float) -> float:
    a = math.fmod(a + math.pi, 2 * math.pi)
    if a <= 0:
        a += 2 * math.pi
    return a - math.pi


def _rect(cx: float, cy: float, w: float, h: float) -> list[Point]:
    return [(cx - w / 2, cy - h / 2), (cx + w / 2, cy - h / 2),
            (cx + w / 2, cy + h / 2), (cx - w / 2, cy + h / 2)]


def _segment_rect(p1: Point, p2: Point, thickness: float) -> list[Point]:
    dx, dy = p2[0] - p1[0], p2[1] - p1[1]
    n = math.hypot(dx, dy) or 1.0
    ox, oy = -dy / n * thickness / 2, dx / n * thickness / 2
    return [(p1[0] - ox, p1[1] - oy), (p2[0] - ox, p2[1] - oy),
            (p2[0] + ox, p2[1] + oy), (p1[0] + ox, p1[1] + oy)]


def robot_footprint(x: float, y: float, yaw: float,
                    length: float = ROBOT_LENGTH, width: float = ROBOT_WIDTH) -> list[Point]:
    """Corners of the robot's rectangle at a pose, CCW."""
    c, s = math.cos(yaw), math.sin(yaw)
    out = []
    for ex, ey in ((length / 2, width / 2), (-length / 2, width / 2),
                   (-length / 2, -width / 2), (length / 2, -width / 2)):
        out.append((x + c * ex - s * ey, y + s * ex + c * ey))
    return out


def convex_overlap(a: Sequence[Point], b: Sequence[Point], tol: float = 1e-9) -> bool:
    """Separating-axis test: do two convex polygons overlap by more than tol?"""
    for poly in (a, b):
        n = len(poly)
        for i in range(n):
            x1, y1 = poly[i]
            x2, y2 = poly[(i + 1) % n]
            ax, ay = y1 - y2, x2 - x1
            la = math.hypot(ax, ay)
            if la == 0:
                continue
            ax, ay = ax / la, ay / la
            pa = [ax * x + ay * y for x, y in a]
            pb = [ax * x + ay * y for x, y in b]
            if max(pa) <= min(pb) + tol or max(pb) <= min(pa) + tol:
                return False
    return True


def segments_intersect(p1: Point, p2: Point, q1: Point, q2: Point) -> bool:
    """Do the closed segments p1-p2 and q1-q2 cross or touch?"""
    def orient(a: Point, b: Point, c: Point) -> float:
        return (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])

    def on(a: Point, b: Point, c: Point) -> bool:
        return (min(a[0], b[0]) - 1e-12 <= c[0] <= max(a[0], b[0]) + 1e-12
                and min(a[1], b[1]) - 1e-12 <= c[1] <= max(a[1], b[1]) + 1e-12)

    d1, d2 = orient(q1, q2, p1), orient(q1, q2, p2)
    d3, d4 = orient(p1, p2, q1), orient(p1, p2, q2)
    if ((d1 > 0) != (d2 > 0)) and ((d3 > 0) != (d4 > 0)) and d1 and d2 and d3 and d4:
        return True
    return ((d1 == 0 and on(q1, q2, p1)) or (d2 == 0 and on(q1, q2, p2))
            or (d3 == 0 and on(p1, p2, q1)) or (d4 == 0 and on(p1, p2, q2)))


def _inside_arena(points: Iterable[Point], arena: Arena, tol: float = 1e-9) -> bool:
    return all(-tol <= x <= arena.width + tol and -tol <= y <= arena.height + tol
               for x, y in points)


# --- YAML -------------------------------------------------------------------
class _Loader(files.SafeLoaderBase):
    """SafeLoader (libyaml's where PyYAML has it) that refuses duplicate keys and reads ``1e3`` as a float."""


def _construct_mapping(loader: _Loader, node: yaml.MappingNode) -> dict:
    seen: set = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=True)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                "while constructing a mapping", node.start_mark,
                f"found duplicate key {key!r}", key_node.start_mark)
        seen.add(key)
    return loader.construct_mapping(node, deep=True)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _construct_mapping)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?(?:[0-9][0-9_]*)(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)


def _line_map(node: Any, path: tuple = (), out: dict | None = None) -> dict:
    """Key path -> 1-based line of its value in the YAML text."""
    if out is None:
        out = {}
    out[path] = node.start_mark.line + 1
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            key = k.value if isinstance(k, yaml.ScalarNode) else None
            out[path + (key,)] = k.start_mark.line + 1
            _line_map(v, path + (key,), out)
            out[path + (key,)] = k.start_mark.line + 1
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            _line_map(v, path + (i,), out)
    return out


def _parse_yaml(text: str, source: str) -> tuple[Any, dict]:
    loader = None
    try:
        loader, node = files.compose_yaml(text, _Loader)
        if node is None:
            raise ScenarioError(source, [("", "the file is empty", None)])
        data = loader.construct_document(node)
    except files.FileProblem as e:
        raise ScenarioError(source, [("", e.reason, e.line)]) from None
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        line = mark.line + 1 if mark else None
        col = f", column {mark.column + 1}" if mark else ""
        reason = f"YAML syntax error{col}: {e.problem or e.context}"
        raise ScenarioError(source, [("", reason, line)]) from None
    except yaml.YAMLError as e:  # pragma: no cover - unmarked errors are rare
        raise ScenarioError(source, [("", f"YAML error: {e}", None)]) from None
    finally:
        if loader is not None:
            loader.dispose()
    return data, _line_map(node)


# --- error reporting ----------------------------------------------------------
_TAGS = {"box", "wall"}
_KEYS = {
    "": list(Scenario.model_fields),
    "arena": list(Arena.model_fields),
    "landmarks": list(Landmark.model_fields),
    "box": list(BoxObstacle.model_fields),
    "wall": list(WallObstacle.model_fields),
    "starts": list(Start.model_fields),
}
_KEYS[""] = ["class" if k == "class_" else k for k in _KEYS[""]]


def _strip_tags(loc: tuple) -> tuple[tuple, str | None]:
    """Drop pydantic's discriminator tag from ('obstacles', 3, 'box', ...)."""
    if len(loc) >= 3 and loc[0] == "obstacles" and isinstance(loc[1], int) and loc[2] in _TAGS:
        return loc[:2] + loc[3:], loc[2]
    return loc, None


def format_path(loc: Sequence) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _line_for(loc: tuple, lines: dict | None) -> int | None:
    if not lines:
        return None
    for n in range(len(loc), -1, -1):
        if loc[:n] in lines:
            return lines[loc[:n]]
    return None


def _short(value: Any) -> str:
    r = repr(value)
    return r if len(r) <= 40 else r[:37] + "..."


def _reason(err: dict, loc: tuple, tag: str | None) -> str:
    kind, msg = err["type"], err["msg"]
    if kind == "extra_forbidden":
        ctx = tag or (loc[0] if len(loc) >= 2 else "")
        allowed = _KEYS.get(ctx, [])
        return f"unknown key (allowed: {', '.join(allowed)})" if allowed else "unknown key"
    if kind == "missing":
        return "required key is missing"
    if kind == "union_tag_not_found":
        return "an obstacle needs 'type': box or wall"
    if kind == "union_tag_invalid":
        return f"unknown obstacle type {_short(err['input'].get('type'))} (expected box or wall)"
    if kind == "value_error":
        msg = msg.removeprefix("Value error, ")
        return msg
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        return f"expected a mapping, got {_short(err['input'])}"
    if kind == "list_type":
        return f"expected a list, got {_short(err['input'])}"
    msg = msg[0].lower() + msg[1:] if msg else msg
    if not isinstance(err.get("input"), (dict, list)):
        msg += f" (got {_short(err['input'])})"
    return msg


# --- cross-entry checks ---------------------------------------------------------
def _between_wall(a: Landmark, b: Landmark) -> tuple[Point, Point] | None:
    """The segment from box a to box b, stopped short of both boxes."""
    dx, dy = b.x - a.x, b.y - a.y
    d = math.hypot(dx, dy)
    ux, uy = dx / d, dy / d
    ta = a.side / math.sqrt(2) + WALL_THICKNESS / 2 + BETWEEN_CLEARANCE
    tb = b.side / math.sqrt(2) + WALL_THICKNESS / 2 + BETWEEN_CLEARANCE
    if d - ta - tb < 0.05:
        return None
    return (a.x + ux * ta, a.y + uy * ta), (b.x - ux * tb, b.y - uy * tb)


def _resolve_wall(ob: WallObstacle, i: int, by_code: dict, arena: Arena,
                  problems: list) -> WallSegment | None:
    if ob.between is None:
        wall = WallSegment(ob.x1, ob.y1, ob.x2, ob.y2, ob.height,  # type: ignore[arg-type]
                           WALL_THICKNESS, i, None)
        if wall.length < 0.05:
            problems.append((("obstacles", i), "wall is shorter than 0.05 m"))
            return None
        if not _inside_arena([(wall.x1, wall.y1), (wall.x2, wall.y2)], arena):
            problems.append((("obstacles", i), "wall end is outside the arena"))
        return wall
    ca, cb = ob.between
    unknown = [k for k, c in enumerate((ca, cb)) if c not in by_code]
    for k in unknown:
        problems.append((("obstacles", i, "between", k), f"no landmark with code {ob.between[k]}"))
    if unknown:
        return None
    if ca == cb:
        problems.append((("obstacles", i, "between"), f"a wall between landmark {ca} and itself"))
        return None
    seg = _between_wall(by_code[ca][1], by_code[cb][1])
    if seg is None:
        problems.append((("obstacles", i, "between"),
                         f"landmarks {ca} and {cb} are too close for a wall between them"))
        return None
    (x1, y1), (x2, y2) = seg
    return WallSegment(x1, y1, x2, y2, ob.height, WALL_THICKNESS, i, (ca, cb))


def _check(scn: Scenario) -> tuple[list[tuple[tuple, str]], tuple[WallSegment, ...]]:
    problems: list[tuple[tuple, str]] = []
    arena = scn.arena
    by_code: dict[int, tuple[int, Landmark]] = {}
    for i, lm in enumerate(scn.landmarks):
        if lm.code in by_code:
            problems.append((("landmarks", i, "code"),
                             f"duplicate code {lm.code} (also landmarks[{by_code[lm.code][0]}])"))
        else:
            by_code[lm.code] = (i, lm)
        if not _inside_arena(lm.corners(), arena):
            problems.append((("landmarks", i),
                             f"landmark {lm.code}'s box ({lm.side:.2f} m square at "
                             f"{lm.x:g}, {lm.y:g}) is not inside the "
                             f"{arena.width:g} x {arena.height:g} m arena"))
        for j in range(i):
            other = scn.landmarks[j]
            if convex_overlap(lm.corners(), other.corners()):
                problems.append((("landmarks", i),
                                 f"landmark {lm.code}'s box overlaps landmark {other.code}'s "
                                 f"(landmarks[{j}])"))
    if scn.target not in by_code:
        codes = ", ".join(str(c) for c in sorted(by_code)) or "none"
        problems.append((("target",), f"target {scn.target} is not one of the landmarks ({codes})"))

    walls: list[WallSegment] = []
    footprints: list[tuple[str, list[Point]]] = []   # obstacles, for the start check
    for i, ob in enumerate(scn.obstacles):
        if isinstance(ob, BoxObstacle):
            poly = ob.corners()
            if not _inside_arena(poly, arena):
                problems.append((("obstacles", i), "box is not inside the arena"))
            footprints.append((f"obstacles[{i}] (box)", poly))
        else:
            wall = _resolve_wall(ob, i, by_code, arena, problems)
            if wall is None:
                continue
            poly = wall.corners()
            walls.append(wall)
            footprints.append((f"obstacles[{i}] (wall)", poly))
        for lm in scn.landmarks:
            if convex_overlap(poly, lm.corners()):
                problems.append((("obstacles", i), f"overlaps landmark {lm.code}'s box"))

    for i, st in enumerate(scn.starts):
        robot = robot_footprint(st.x, st.y, st.yaw)
        if not _inside_arena(robot, arena):
            problems.append((("starts", i),
                             f"the robot ({ROBOT_LENGTH:g} x {ROBOT_WIDTH:g} m) at this pose "
                             "is not inside the arena"))
        for lm in scn.landmarks:
            if convex_overlap(robot, lm.corners()):
                problems.append((("starts", i), f"the robot at this pose overlaps landmark {lm.code}"))
        for what, poly in footprints:
            if convex_overlap(robot, poly):
                problems.append((("starts", i), f"the robot at this pose overlaps {what}"))
    return problems, tuple(walls)


# --- public entry points --------------------------------------------------------
def parse_scenario(data: Any, source: str | Path = "<string>") -> Scenario:
    """Validate scenario data (a mapping, or YAML/JSON text) from ``source``."""
    source = str(source)
    lines: dict | None = None
    if isinstance(data, (str, bytes)):
        if len(data) > files.MAX_FILE_BYTES:
            raise ScenarioError(source, [("", f"more than the limit of {files.MAX_FILE_BYTES} bytes", None)])
        text = data.decode("utf-8") if isinstance(data, bytes) else data
        data, lines = _parse_yaml(text, source)
    if not isinstance(data, dict):
        raise ScenarioError(source, [("", f"expected a mapping at the top level, got "
                                          f"{type(data).__name__}", 1 if lines else None)])
    try:
        scn = Scenario.model_validate(data)
    except ValidationError as e:
        problems = []
        for err in e.errors():
            loc, tag = _strip_tags(tuple(err["loc"]))
            problems.append((format_path(loc), _reason(err, loc, tag), _line_for(loc, lines)))
        raise ScenarioError(source, problems) from None
    found, walls = _check(scn)
    if found:
        raise ScenarioError(source, [(format_path(loc), reason, _line_for(loc, lines))
                                     for loc, reason in found])
    scn._path = source
    scn._walls = walls
    return scn


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario file (YAML or JSON) of at most 1 MiB."""
    p = Path(path)
    try:
        text = files.read_text(p)
    except files.FileProblem as e:
        raise ScenarioError(str(p), [("", e.reason, e.line)]) from None
    return parse_scenario(text, source=str(p))


SCENARIO_DIR = Path(__file__).with_name("scenarios")


def shipped_scenarios() -> list[Path]:
    """The scenario files shipped in ``sim/scenarios``."""
    return sorted(SCENARIO_DIR.glob("*.yaml"))
