"""Random scenarios of the paper's four classes, each checked feasible.

``generate(cls, count, seed, options=GenOptions())`` returns ``count``
scenario mappings in the format of ``sim/scenario.py`` (what
``parse_scenario`` takes and ``write_scenarios`` writes as YAML files that
``load_scenario`` reads).  The classes follow the paper (section 7.1):

1. the target landmark alone, no obstacles;
2. the target and small boxes (``box_size`` a side) scattered near the
   straight lines from the starts to the target, some of them in clusters
   (a box put next to another one, ``cluster_gap`` apart), the others at
   least ``box_spacing`` from every box;
3. the target and ``landmarks`` other landmarks, no obstacles;
4. as 3, plus ``walls`` walls, each between two landmarks and across the
   straight path from at least one start to the target; every start's
   straight path is crossed by at least one wall.  With ``chain_prob`` a
   wall starts at a landmark of an earlier wall (a bent barrier).

Every layout is checked feasible from the truth before it is accepted
(``sim/freespace.py``): the robot's footprint at any heading, grown by
``feasibility_margin``, has a collision-free path from every start into the
referee's success region round the target; every start has that clearance
too.  A layout that fails is drawn again, at most ``max_tries`` times, then
:class:`GenerationError` says what failed most.

Deterministic: scenario ``i`` comes from ``numpy.random.default_rng([seed,
cls, i])`` alone, so the same arguments give the same scenarios (and the
first k of a larger count are the same k).
"""
from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable

import numpy as np
from shapely.geometry import LineString, Point, Polygon

from schemas import label as L
from .freespace import BUFFER_EXCESS, ROBOT_RADIUS_M, FreeSpace
from .scenario import (
    LANDMARK_SIDE,
    MAX_CODE,
    MIN_CODE,
    WALL_THICKNESS,
    ScenarioError,
    Scenario,
    _between_wall,
    load_scenario,
    parse_scenario,
    segments_intersect,
)

Range = tuple[float, float]


@dataclass(frozen=True)
class GenOptions:
    """What a generated scenario may look like.  A ``(lo, hi)`` pair is drawn
    uniformly (integers inclusive at both ends)."""

    arena_width: Range = (6.0, 12.0)        # m, the arena's sides
    arena_height: Range = (6.0, 12.0)
    starts: tuple[int, int] = (3, 3)        # starts per scenario
    start_heading: Range = (-180.0, 180.0)  # degrees, any heading
    min_start_distance: float = 3.0         # m, start to the target's centre at least
    # classes 1-2 (the paper's): the target is in sight from every start, within the double-size label's
    # 8 m range; beyond it, finding the target is a search the paper's agents do not make (None: no limit)
    max_sighted_distance: float | None = 7.5
    start_spread: float = 3.0               # m, every start within this of the first one
    min_start_gap: float = 1.0              # m, between two starts
    # the paper's target is the double-size landmark, seen from 8 m (a standard one only from 3 m: a
    # scale-1 target far off is a search problem the paper's agents do not address); (1.0, 2.0) for both
    target_scales: tuple[float, ...] = (2.0,)          # drawn uniformly (repeat one to weight it)
    target_label_z: Range = (0.2, 1.2)      # m, height of the target label's centre (never below its half sheet)
    landmarks: tuple[int, int] = (6, 14)    # classes 3-4: landmarks besides the target
    landmark_scales: tuple[float, ...] = (1.0, 1.0, 1.0, 2.0)
    landmark_label_z: Range | None = None   # m; None: the box's own (0.30 m times scale)
    landmark_min_distance: float = 1.0      # m, between landmark centres
    edge_margin: float = 0.3                # m, a landmark's or a box's footprint from the arena's walls
    boxes: tuple[int, int] = (0, 10)        # class 2: small obstacles
    box_size: Range = (0.2, 0.4)            # m, each side of a box, drawn apart
    box_line_offset: float = 1.0            # m, a box centre from the nearest start-target line at most
    box_spacing: float = 0.9                # m, a scattered box's centre from every other box's
    cluster_prob: float = 0.35              # chance that a box joins a cluster (next to an earlier box)
    cluster_gap: Range = (0.05, 0.4)        # m, a cluster box's edge gap to its neighbour
    box_target_gap: float = 0.5             # m, a box's footprint from the target's at least
    walls: tuple[int, int] = (1, 4)         # class 4
    wall_span: Range = (1.2, 4.0)           # m, between the centres of a wall's two landmarks
    chain_prob: float = 0.4                 # chance that a wall starts at an earlier wall's landmark
    block_every_start: bool = True          # class 4: every start's straight path crosses a wall
    feasibility_margin: float = 0.05        # m, added to the robot's radius for the feasibility check
    max_tries: int = 500                    # layouts drawn per scenario before giving up

    def __post_init__(self) -> None:
        def rng(name, lo_min=0.0):
            lo, hi = getattr(self, name)
            if not (lo_min <= lo <= hi):
                raise ValueError(f"GenOptions.{name}: need {lo_min} <= lo <= hi, got {(lo, hi)}")
        for name in ("arena_width", "arena_height"):
            rng(name, 3.0)
            if getattr(self, name)[1] > 1000:
                raise ValueError(f"GenOptions.{name}: at most 1000 m")
        for name in ("starts", "landmarks", "boxes", "walls", "box_size", "cluster_gap", "wall_span",
                     "target_label_z"):
            rng(name)
        if self.starts[0] < 1:
            raise ValueError("GenOptions.starts: at least one start")
        if self.landmarks[1] > MAX_CODE - MIN_CODE:
            raise ValueError(f"GenOptions.landmarks: at most {MAX_CODE - MIN_CODE} besides the target "
                             f"(codes {MIN_CODE}-{MAX_CODE})")
        if not -720 <= self.start_heading[0] <= self.start_heading[1] <= 720:
            raise ValueError("GenOptions.start_heading: need -720 <= lo <= hi <= 720")
        if self.box_size[0] <= 0 or self.wall_span[0] <= 0 or self.target_label_z[0] <= 0:
            raise ValueError("GenOptions: box_size, wall_span and target_label_z must be positive")
        if self.landmark_label_z is not None and not 0 < self.landmark_label_z[0] <= self.landmark_label_z[1]:
            raise ValueError("GenOptions.landmark_label_z: need 0 < lo <= hi")
        for name in ("target_scales", "landmark_scales"):
            v = getattr(self, name)
            if not v or any(not 0 < s <= 5 for s in v):
                raise ValueError(f"GenOptions.{name}: one or more scales in (0, 5]")
        for name in ("cluster_prob", "chain_prob"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"GenOptions.{name}: a probability")
        if self.max_tries < 1 or self.feasibility_margin < 0:
            raise ValueError("GenOptions: max_tries >= 1, feasibility_margin >= 0")


class GenerationError(RuntimeError):
    """No acceptable layout was found within ``max_tries``."""


class _Reject(Exception):
    """This layout is refused; the reason counts towards the error message."""


# --- small helpers ------------------------------------------------------------------
def _r2(v: float) -> float:
    return float(round(v, 2))


def _uniform(rng, r: Range) -> float:
    return float(rng.uniform(r[0], r[1])) if r[1] > r[0] else float(r[0])


def _integer(rng, r: tuple[int, int]) -> int:
    return int(rng.integers(r[0], r[1] + 1))


def _square(x: float, y: float, side: float) -> Polygon:
    h = side / 2
    return Polygon([(x - h, y - h), (x + h, y - h), (x + h, y + h), (x - h, y + h)])


def _rect(x: float, y: float, w: float, h: float) -> Polygon:
    return Polygon([(x - w / 2, y - h / 2), (x + w / 2, y - h / 2), (x + w / 2, y + h / 2), (x - w / 2, y + h / 2)])


class _Layout:
    """One scenario being drawn, with what the placement checks need."""

    def __init__(self, cls: int, rng: np.random.Generator, opt: GenOptions) -> None:
        self.cls, self.rng, self.opt = cls, rng, opt
        self.clear = (ROBOT_RADIUS_M + opt.feasibility_margin) * (1.0 + BUFFER_EXCESS)   # a start's free disc
        self.W = _r2(round(_uniform(rng, opt.arena_width), 1))
        self.H = _r2(round(_uniform(rng, opt.arena_height), 1))
        self.codes = [int(c) for c in rng.permutation(np.arange(MIN_CODE, MAX_CODE + 1))]
        self.landmarks: list[dict] = []
        self.obstacles: list[dict] = []
        self.starts: list[dict] = []
        self.foot: list[Polygon] = []          # footprints placed so far (landmarks, boxes, walls)
        self.wall_polys: list[Polygon] = []

    # --- placement -----------------------------------------------------------------
    def inside(self, poly: Polygon, margin: float) -> bool:
        x0, y0, x1, y1 = poly.bounds
        return x0 >= margin and y0 >= margin and x1 <= self.W - margin and y1 <= self.H - margin

    def clear_of_starts(self, poly: Polygon) -> bool:
        return all(poly.distance(Point(s["x"], s["y"])) >= self.clear for s in self.starts)

    def add_landmark(self, x: float, y: float, scale: float, label_z: float) -> dict:
        lm = {"code": self.codes[len(self.landmarks)], "x": _r2(x), "y": _r2(y), "scale": float(scale),
              "label_z": _r2(label_z)}
        self.landmarks.append(lm)
        self.foot.append(_square(lm["x"], lm["y"], LANDMARK_SIDE * scale))
        return lm

    def landmark_ok(self, x: float, y: float, scale: float) -> bool:
        poly = _square(x, y, LANDMARK_SIDE * scale)
        if not self.inside(poly, self.opt.edge_margin) or not self.clear_of_starts(poly):
            return False
        if any(math.dist((x, y), (m["x"], m["y"])) < self.opt.landmark_min_distance for m in self.landmarks):
            return False
        return all(poly.distance(w) >= 0.3 for w in self.wall_polys)

    def other_landmark(self, x: float | None = None, y: float | None = None) -> dict | None:
        """A non-target landmark at (x, y), or anywhere free if not given."""
        opt, rng = self.opt, self.rng
        scale = float(rng.choice(opt.landmark_scales))
        z = (_uniform(rng, opt.landmark_label_z) if opt.landmark_label_z is not None
             else L.DEFAULT_LABEL_Z * scale)
        for _ in range(1 if x is not None else 60):
            px = x if x is not None else rng.uniform(0, self.W)
            py = y if y is not None else rng.uniform(0, self.H)
            px, py = _r2(px), _r2(py)
            if self.landmark_ok(px, py, scale):
                return self.add_landmark(px, py, scale, z)
        return None

    # --- the parts of a scenario ------------------------------------------------------
    def place_target(self) -> None:
        opt, rng = self.opt, self.rng
        scale = float(rng.choice(opt.target_scales))
        lo = max(opt.target_label_z[0], L.SHEET_H_M * scale / 2)
        z = _uniform(rng, (lo, max(lo, opt.target_label_z[1])))
        side = LANDMARK_SIDE * scale
        m = opt.edge_margin + side / 2
        if self.W - 2 * m <= 0 or self.H - 2 * m <= 0:
            raise _Reject("arena too small for the target")
        self.add_landmark(rng.uniform(m, self.W - m), rng.uniform(m, self.H - m), scale, z)

    def place_starts(self, n: int) -> None:
        opt, rng = self.opt, self.rng
        tx, ty = self.landmarks[0]["x"], self.landmarks[0]["y"]
        target = self.foot[0]
        m = self.clear
        for k in range(n):
            for _ in range(200):
                if k == 0:
                    x, y = rng.uniform(m, self.W - m), rng.uniform(m, self.H - m)
                else:
                    a, r = rng.uniform(0, 2 * math.pi), opt.start_spread * math.sqrt(rng.uniform())
                    x, y = self.starts[0]["x"] + r * math.cos(a), self.starts[0]["y"] + r * math.sin(a)
                x, y = _r2(x), _r2(y)
                if not (m <= x <= self.W - m and m <= y <= self.H - m):
                    continue
                if k and math.dist((x, y), (self.starts[0]["x"], self.starts[0]["y"])) > opt.start_spread:
                    continue
                if math.dist((x, y), (tx, ty)) < opt.min_start_distance:
                    continue
                if self.cls in (1, 2) and opt.max_sighted_distance is not None \
                        and math.dist((x, y), (tx, ty)) > opt.max_sighted_distance:
                    continue
                if target.distance(Point(x, y)) < self.clear:
                    continue
                if any(math.dist((x, y), (s["x"], s["y"])) < opt.min_start_gap for s in self.starts):
                    continue
                theta = float(round(_uniform(rng, opt.start_heading)))
                self.starts.append({"x": x, "y": y, "theta": theta})
                break
            else:
                raise _Reject("no room for the starts")

    def lines(self) -> list[LineString]:
        t = self.landmarks[0]
        return [LineString([(s["x"], s["y"]), (t["x"], t["y"])]) for s in self.starts]

    def place_boxes(self, n: int) -> None:
        opt, rng = self.opt, self.rng
        lines = self.lines()
        target = self.foot[0]
        boxes: list[Polygon] = []
        for _ in range(n):
            for _try in range(100):
                w, h = _r2(_uniform(rng, opt.box_size)), _r2(_uniform(rng, opt.box_size))
                cluster = boxes and rng.uniform() < opt.cluster_prob
                if cluster:
                    nb = boxes[int(rng.integers(len(boxes)))]
                    (bx, by), (bw, bh) = nb.centroid.coords[0], (nb.bounds[2] - nb.bounds[0], nb.bounds[3] - nb.bounds[1])
                    gap = _uniform(rng, opt.cluster_gap)
                    side = int(rng.integers(4))
                    if side < 2:     # to the right or left
                        sx = 1 if side == 0 else -1
                        x = bx + sx * (bw / 2 + gap + w / 2)
                        y = by + rng.uniform(-0.5, 0.5) * (bh + h) * 0.8
                    else:            # above or below
                        sy = 1 if side == 2 else -1
                        y = by + sy * (bh / 2 + gap + h / 2)
                        x = bx + rng.uniform(-0.5, 0.5) * (bw + w) * 0.8
                else:
                    line = lines[int(rng.integers(len(lines)))]
                    p = line.interpolate(rng.uniform(0.15, 0.9), normalized=True)
                    (x0, y0), (x1, y1) = line.coords
                    d = math.hypot(x1 - x0, y1 - y0)
                    off = rng.uniform(-opt.box_line_offset, opt.box_line_offset)
                    x, y = p.x - off * (y1 - y0) / d, p.y + off * (x1 - x0) / d
                x, y = _r2(x), _r2(y)
                poly = _rect(x, y, w, h)
                if min(ln.distance(Point(x, y)) for ln in lines) > opt.box_line_offset:
                    continue
                if not self.inside(poly, opt.edge_margin) or not self.clear_of_starts(poly):
                    continue
                if poly.distance(target) < opt.box_target_gap:
                    continue
                if any(poly.distance(b) < opt.cluster_gap[0] for b in boxes):
                    continue
                if not cluster and any(math.dist((x, y), b.centroid.coords[0]) < opt.box_spacing for b in boxes):
                    continue
                boxes.append(poly)
                self.foot.append(poly)
                self.obstacles.append({"type": "box", "x": x, "y": y, "w": w, "h": h})
                break
            else:
                raise _Reject("no room for a box")

    def place_walls(self, k: int) -> None:
        """Walls between landmark pairs across the starts' straight paths."""
        opt, rng = self.opt, self.rng
        lines = self.lines()
        ends: list[int] = []                    # landmark indices that end a wall
        pairs: list[tuple[int, int]] = []
        crossed = [False] * len(lines)
        for _ in range(k):
            for _try in range(60):
                open_lines = [i for i, c in enumerate(crossed) if not c] or list(range(len(lines)))
                line = lines[int(rng.choice(open_lines))]
                D = line.length
                lo, hi = max(0.2, 1.0 / D), min(0.85, 1.0 - 1.2 / D)
                if lo >= hi:
                    raise _Reject("a start too near the target for a wall")
                p = line.interpolate(rng.uniform(lo, hi), normalized=True)
                span = _uniform(rng, opt.wall_span)
                new: list[tuple[float, float]] = []
                if ends and rng.uniform() < opt.chain_prob:
                    ia = ends[int(rng.integers(len(ends)))]
                    a = self.landmarks[ia]
                    dx, dy = p.x - a["x"], p.y - a["y"]
                    dp = math.hypot(dx, dy)
                    if dp < 0.6 or span < dp + 0.5:
                        continue
                    new = [(a["x"] + dx / dp * span, a["y"] + dy / dp * span)]
                    idx = [ia]
                else:
                    (x0, y0), (x1, y1) = line.coords
                    ang = math.atan2(y1 - y0, x1 - x0) + math.pi / 2 + math.radians(rng.uniform(-35, 35))
                    f = rng.uniform(0.25, 0.75)
                    ux, uy = math.cos(ang), math.sin(ang)
                    new = [(p.x - f * span * ux, p.y - f * span * uy), (p.x + (1 - f) * span * ux, p.y + (1 - f) * span * uy)]
                    idx = []
                mark = (len(self.landmarks), len(self.foot))
                ok = True
                for x, y in new:
                    lm = self.other_landmark(_r2(x), _r2(y))
                    if lm is None:
                        ok = False
                        break
                    idx.append(len(self.landmarks) - 1)
                seg = None
                if ok:
                    a, b = (self.landmarks[i] for i in idx)
                    seg = _between_wall(_lm(a), _lm(b))
                    ok = seg is not None
                if ok:
                    poly = LineString(seg).buffer(WALL_THICKNESS / 2, cap_style="flat")
                    lm_polys = [_square(m["x"], m["y"], LANDMARK_SIDE * m["scale"])
                                for j, m in enumerate(self.landmarks) if j not in idx]
                    ok = (any(ln.intersects(LineString(seg)) for ln in lines)
                          and all(poly.distance(q) >= 0.3 for q in lm_polys)
                          and self.clear_of_starts(poly)
                          and all(_walls_ok(seg, pairs, idx, self.landmarks, pq) for pq in pairs))
                if not ok:
                    del self.landmarks[mark[0]:]
                    del self.foot[mark[1]:]
                    continue
                pairs.append((idx[0], idx[1]))
                self.wall_polys.append(poly)
                self.foot.append(poly)
                for i in idx:
                    if i not in ends:
                        ends.append(i)
                for i, ln in enumerate(lines):
                    crossed[i] = crossed[i] or ln.intersects(LineString(seg))
                self.obstacles.append({"type": "wall", "between": [self.landmarks[idx[0]]["code"],
                                                                   self.landmarks[idx[1]]["code"]]})
                break
            else:
                raise _Reject("no room for a wall")
        if opt.block_every_start and not all(crossed):
            raise _Reject("a start's straight path crossed by no wall")

    def fill_landmarks(self, n: int) -> None:
        while len(self.landmarks) - 1 < n:
            if self.other_landmark() is None:
                raise _Reject("no room for a landmark")

    def mapping(self, name: str) -> dict:
        return {
            "name": name,
            "class": self.cls,
            "arena": {"width": self.W, "height": self.H},
            "target": self.landmarks[0]["code"],
            "landmarks": self.landmarks,
            "obstacles": self.obstacles,
            "starts": self.starts,
        }


def _lm(d: dict):
    from .scenario import Landmark
    return Landmark(code=d["code"], x=d["x"], y=d["y"], scale=d["scale"], label_z=d["label_z"])


def _walls_ok(seg, pairs, idx, landmarks, pq) -> bool:
    """A new wall may cross no earlier wall; two that share a landmark part
    there at 30 degrees at least (they never lie along each other)."""
    shared = set(pq) & set(idx)
    if shared:
        c = landmarks[shared.pop()]
        ends = [landmarks[i] for i in (*pq, *idx) if landmarks[i] is not c]
        if len(ends) < 2:
            return False                       # the same pair twice
        a1, a2 = (math.atan2(e["y"] - c["y"], e["x"] - c["x"]) for e in ends[:2])
        return abs((a1 - a2 + math.pi) % (2 * math.pi) - math.pi) >= math.radians(30)
    a, b = (_lm(landmarks[i]) for i in pq)
    other = _between_wall(a, b)
    return not segments_intersect(seg[0], seg[1], other[0], other[1])


# --- feasibility ------------------------------------------------------------------------
def feasibility(scenario: Scenario, margin: float = 0.05) -> list[float]:
    """Per start, the shortest path (m) into the success region for the
    robot's footprint grown by ``margin``; ``inf`` where there is none, or
    where the start itself lacks that clearance."""
    fs = FreeSpace(scenario, ROBOT_RADIUS_M + margin)
    out = []
    for st in scenario.starts:
        if not fs.free.covers(Point(st.x, st.y)):
            out.append(math.inf)
        else:
            out.append(fs.path(st.x, st.y)[0])
    return out


# --- the API --------------------------------------------------------------------------------
def scenario_name(cls: int, seed: int, index: int) -> str:
    return f"gen_class{cls}_seed{seed}_{index:03d}"


def generate_one(cls: int, seed: int, index: int, options: GenOptions | None = None, *,
                 report: Counter | None = None) -> dict:
    """Scenario ``index`` of ``generate(cls, ..., seed)``.  The counts (starts,
    boxes, landmarks, walls) are drawn first and kept; the layout is drawn
    again until it passes.  ``report`` (if given) counts the refusals by
    reason, and the layouts drawn under ``"tries"``."""
    opt = options or GenOptions()
    if cls not in (1, 2, 3, 4):
        raise ValueError(f"class must be 1, 2, 3 or 4, not {cls!r}")
    if seed < 0 or index < 0:
        raise ValueError("seed and index must be >= 0")
    rng = np.random.default_rng([seed, cls, index])
    n_starts = _integer(rng, opt.starts)
    n_boxes = _integer(rng, opt.boxes) if cls == 2 else 0
    n_landmarks = _integer(rng, opt.landmarks) if cls in (3, 4) else 0
    n_walls = _integer(rng, opt.walls) if cls == 4 else 0
    why: Counter = Counter()
    name = scenario_name(cls, seed, index)
    for tries in range(1, opt.max_tries + 1):
        lay = _Layout(cls, rng, opt)
        try:
            lay.place_target()
            lay.place_starts(n_starts)
            if cls == 2:
                lay.place_boxes(n_boxes)
            if cls == 4:
                lay.place_walls(n_walls)
            if cls in (3, 4):
                lay.fill_landmarks(max(n_landmarks, len(lay.landmarks) - 1))
            data = lay.mapping(name)
            try:
                scn = parse_scenario(data, source=name)
            except ScenarioError as e:          # a check of ours missed something: draw again
                raise _Reject(f"refused by sim.scenario: {e.problems[0][1]}") from None
            if not all(math.isfinite(d) for d in feasibility(scn, opt.feasibility_margin)):
                raise _Reject("infeasible: no free path from a start to the target")
            if report is not None:
                report.update(why)
                report["tries"] += tries
            return data
        except _Reject as e:
            why[str(e)] += 1
    if report is not None:
        report.update(why)
        report["tries"] += opt.max_tries
    top = ", ".join(f"{r} ({n})" for r, n in why.most_common(3))
    raise GenerationError(f"class {cls}, seed {seed}, scenario {index} ({n_starts} starts, {n_boxes} boxes, "
                          f"{n_landmarks} landmarks, {n_walls} walls): no acceptable layout in "
                          f"{opt.max_tries} tries; most refused for: {top}")


def generate(cls: int, count: int, seed: int, *, options: GenOptions | None = None) -> list[dict]:
    """``count`` feasible scenarios of class ``cls`` (1-4), as mappings in
    the scenario-file format, deterministic in (cls, seed, options)."""
    if count < 0:
        raise ValueError("count must be >= 0")
    return [generate_one(cls, seed, i, options) for i in range(count)]


def _flow(d: dict) -> str:
    def val(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if isinstance(v, float):
            return repr(float(v))
        if isinstance(v, (list, tuple)):
            return "[" + ", ".join(val(x) for x in v) + "]"
        if isinstance(v, str):
            return v
        return str(v)
    return "{" + ", ".join(f"{k}: {val(v)}" for k, v in d.items()) + "}"


def to_yaml(data: dict, comment: str = "") -> str:
    """A scenario mapping as a YAML file in the shipped files' layout."""
    out = [f"# {line}".rstrip() for line in comment.splitlines()]
    out += [f"name: {data['name']}", f"class: {data['class']}", f"arena: {_flow(data['arena'])}",
            f"target: {data['target']}", "landmarks:"]
    out += [f"  - {_flow(lm)}" for lm in data["landmarks"]]
    out += ["obstacles:" if data.get("obstacles") else "obstacles: []"]
    out += [f"  - {_flow(ob)}" for ob in data.get("obstacles", [])]
    out += ["starts:"] + [f"  - {_flow(st)}" for st in data["starts"]]
    return "\n".join(out) + "\n"


def write_scenarios(scenarios: Iterable[dict], out_dir: str | Path) -> list[Path]:
    """Write each mapping to ``out_dir/<name>.yaml`` (the folder is made),
    check that ``load_scenario`` reads it back, and return the paths."""
    from .freespace import optimal_path_m

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for data in scenarios:
        scn = parse_scenario(data, source=data["name"])
        opt = ", ".join(f"{optimal_path_m(scn, i):.2f}" for i in range(len(scn.starts)))
        comment = (f"Generated by sim/generate.py: class {data['class']}, {len(scn.landmarks)} landmark(s), "
                   f"{len(scn.boxes)} box(es), {len(scn.walls)} wall(s).\n"
                   f"Checked feasible from every start; shortest free paths to the target (m): {opt}")
        p = out / f"{data['name']}.yaml"
        p.write_text(to_yaml(data, comment), encoding="utf-8")
        back = load_scenario(p)
        if back.model_dump(by_alias=True) != scn.model_dump(by_alias=True):   # pragma: no cover
            raise RuntimeError(f"{p}: the written file does not read back as generated")
        paths.append(p)
    return paths
