"""``qnav bench map``: tightness and speed of the Map Manager library.

* ``containment`` / ``width_ratio_median`` -- random good configurations as
  in the issue: the twin beta-units ABC/D and ACD/B of two equilateral regions
  of side 2 m (a rhombus), created from one viewpoint and used from another,
  each 2 to 5 m from the rhombus, every sighting with 5-15 % distance and 2-5
  degree heading imprecision (support half-widths) and a true value drawn
  uniformly inside the support.  ``containment`` is the fraction of
  estimates whose support holds the true location (distance and heading);
  ``width_ratio_median`` the median, over estimates and over both
  coordinates, of the support width divided by the exact range of the same
  computation, found by dense sampling of the 14-dimensional input box
  (random points, half of them pushed to the box's corners).  Sampling
  finds an inner approximation of the exact range, so the ratio is, if
  anything, overstated.  ``outer_bound_rate`` is the stricter fraction of
  estimates whose support holds *every* sampled value.  For comparison the
  same units computed by Cramer's rule in the plain interval arithmetic of
  3.2.1 (``naive_*``).
* ``update_ms`` -- one :meth:`MapCore.update` with N landmarks all in the
  sightings (a jittered 2 m grid, the robot inside it, every location known
  to +-0.2 m in distance and across -- as from the Visual Memory after
  seeing them close; distance-proportional imprecision from a single
  viewpoint makes far landmarks of a 1000-point grid metres wide and the map
  is rebuilt at every frame -- the measurement error uniform within 30 % of
  the support),
  after the map is built (median over updates, the robot moving a little
  each time, so repairs and rebuilds triggered by noise are included; their
  counts are in ``detail``).
* ``propagate_ms`` -- one full propagation when only the three landmarks of
  one region are sighted and every other location is computed through the
  beta-units.
"""
from __future__ import annotations

import math
import time

import numpy as np

from services.core.fuzzy import Fuzzy, FuzzyError, fcos, fsin
from services.map_manager.beta import barycentric, beta_sets, estimate, loc_from_fuzzy

SIZES = (10, 30, 100, 1000)


# --------------------------------------------------------- configurations
def _rot(a: float) -> np.ndarray:
    return np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])


def rhombus(rng) -> np.ndarray:
    """A, B, C, D of two equilateral regions ABC, ACD of side 2 m."""
    A, B, C = np.array([0.0, 0.0]), np.array([2.0, 0.0]), np.array([1.0, math.sqrt(3.0)])
    P = np.stack([A, B, C, A + C - B])
    P -= P.mean(axis=0)
    return P @ _rot(rng.uniform(0, 2 * math.pi)).T


def egocentric(P: np.ndarray, rng, dmin: float = 2.0, dmax: float = 5.0) -> tuple[np.ndarray, np.ndarray]:
    """True (distance, heading) of points P from a random viewpoint dmin..dmax m away."""
    d, a = rng.uniform(dmin, dmax), rng.uniform(0, 2 * math.pi)
    Q = (P - d * np.array([math.cos(a), math.sin(a)])) @ _rot(-rng.uniform(-math.pi, math.pi)).T
    return np.hypot(Q[:, 0], Q[:, 1]), np.arctan2(Q[:, 1], Q[:, 0])


def noisy_sighting(r: float, phi: float, sd: float, sh: float, rng, noise: float = 1.0) -> tuple[Fuzzy, Fuzzy]:
    """Triangular fuzzy (distance, heading) with support half-widths sd*r_m, sh,
    around a measurement such that the truth is uniformly inside ``noise``
    times the support (1: anywhere in it)."""
    u, v = noise * rng.uniform(-1, 1, 2)
    rm = r / (1.0 + u * sd)
    return Fuzzy.around(rm, sd * rm), Fuzzy.around(phi - v * sh, sh)


def _sample_box(loc: np.ndarray, n: int, rng, level: int = 0) -> np.ndarray:
    """n points (n, k, 2) of the polar boxes loc (k, 4, NL) at a level; half at corners."""
    k = loc.shape[0]
    t, s = rng.uniform(0, 1, (n, k)), rng.uniform(0, 1, (n, k))
    t[: n // 2], s[: n // 2] = np.round(t[: n // 2]), np.round(s[: n // 2])
    r = loc[:, 0, level] + t * (loc[:, 1, level] - loc[:, 0, level])
    p = loc[:, 2, level] + s * (loc[:, 3, level] - loc[:, 2, level])
    return np.stack([r * np.cos(p), r * np.sin(p)], axis=-1)


def _wrap(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


def naive_estimate(loc4: list[tuple[Fuzzy, Fuzzy]], loc3: list[tuple[Fuzzy, Fuzzy]]):
    """Eq. (1) by Cramer's rule and eq. (2) in the interval arithmetic of
    3.2.1 (the baseline the issue measured).  Returns the x, y of D or None
    when the determinant's support holds 0."""
    X = [(r * fcos(p), r * fsin(p)) for r, p in loc4]
    (ax, ay), (bx, by), (cx, cy), (dx, dy) = X
    det = (bx - ax) * (cy - ay) - (cx - ax) * (by - ay)
    try:
        inv = det.reciprocal()
    except FuzzyError:
        return None
    ba = ((bx - dx) * (cy - dy) - (cx - dx) * (by - dy)) * inv
    bb = ((cx - dx) * (ay - dy) - (ax - dx) * (cy - dy)) * inv
    bc = 1.0 - ba - bb
    Y = [(r * fcos(p), r * fsin(p)) for r, p in loc3]
    return ba * Y[0][0] + bb * Y[1][0] + bc * Y[2][0], ba * Y[0][1] + bb * Y[1][1] + bc * Y[2][1]


def tightness(trials: int = 300, samples: int = 20000, seed: int = 1) -> dict:
    """Containment and width ratios of the twin beta-units (see module doc)."""
    rng = np.random.default_rng(seed)
    contained = outer = n = refused = 0
    ratios_r, ratios_p, widths, exact_w = [], [], [], []
    naive_ref = naive_n = 0
    naive_w = []
    for _ in range(trials):
        P = rhombus(rng)
        r1, p1 = egocentric(P, rng)
        r2, p2 = egocentric(P, rng)
        sd1, sh1 = rng.uniform(0.05, 0.15, 4), np.radians(rng.uniform(2, 5, 4))
        sd2, sh2 = rng.uniform(0.05, 0.15, 4), np.radians(rng.uniform(2, 5, 4))
        f1 = [noisy_sighting(r1[i], p1[i], sd1[i], sh1[i], rng) for i in range(4)]
        f2 = [noisy_sighting(r2[i], p2[i], sd2[i], sh2[i], rng) for i in range(4)]
        for order in ((0, 1, 2, 3), (0, 2, 3, 1)):  # ABC/D and its twin ACD/B
            loc4 = np.stack([loc_from_fuzzy(*f1[i]) for i in order])
            loc3 = np.stack([loc_from_fuzzy(*f2[i]) for i in order[:3]])
            naive_n += 1
            nv = naive_estimate([f1[i] for i in order], [f2[i] for i in order[:3]])
            if nv is None:
                naive_ref += 1
            bs = beta_sets(loc4[None])
            if not bs.ok[0]:
                refused += 1
                continue
            out = estimate(bs, loc3[None])[0]
            n += 1
            tr, tp = r2[order[3]], p2[order[3]]
            in_r = out[0, 0] - 1e-9 <= tr <= out[1, 0] + 1e-9
            in_p = (tp - out[2, 0]) % (2 * math.pi) <= out[3, 0] - out[2, 0] + 1e-9
            contained += bool(in_r and in_p)
            # exact range of the same computation by dense sampling
            S4, S3 = _sample_box(loc4, samples, rng), _sample_box(loc3, samples, rng)
            b, det = barycentric(S4[:, 0], S4[:, 1], S4[:, 2], S4[:, 3])
            Dp = np.einsum("ni,nij->nj", b, S3)
            sr = np.hypot(Dp[:, 0], Dp[:, 1])
            ang = np.arctan2(Dp[:, 1], Dp[:, 0])
            cen = 0.5 * (out[2, -1] + out[3, -1])
            sp = cen + _wrap(ang - cen)
            ok = (sr.min() >= out[0, 0] - 1e-9) and (sr.max() <= out[1, 0] + 1e-9) and \
                 (sp.min() >= out[2, 0] - 1e-9) and (sp.max() <= out[3, 0] + 1e-9)
            outer += bool(ok)
            ratios_r.append((out[1, 0] - out[0, 0]) / max(sr.max() - sr.min(), 1e-12))
            ratios_p.append((out[3, 0] - out[2, 0]) / max(sp.max() - sp.min(), 1e-12))
            widths.append(out[1, 0] - out[0, 0])
            exact_w.append(sr.max() - sr.min())
            if nv is not None:
                naive_w.append(math.hypot(nv[0].width(0.0), nv[1].width(0.0)))
    return {
        "containment": contained / max(n, 1),
        "outer_bound_rate": outer / max(n, 1),
        "width_ratio_median": float(np.median(ratios_r + ratios_p)) if n else float("nan"),
        "width_ratio_median_distance": float(np.median(ratios_r)) if n else float("nan"),
        "width_ratio_median_heading": float(np.median(ratios_p)) if n else float("nan"),
        "width_ratio_p95": float(np.percentile(ratios_r + ratios_p, 95)) if n else float("nan"),
        "distance_support_median_m": float(np.median(widths)) if n else float("nan"),
        "exact_distance_range_median_m": float(np.median(exact_w)) if n else float("nan"),
        "estimates": n,
        "refused_rate": refused / max(n + refused, 1),
        "naive_refused_rate": naive_ref / max(naive_n, 1),
        "naive_xy_support_diagonal_median_m": float(np.median(naive_w)) if naive_w else float("nan"),
    }


# ------------------------------------------------------------------ speed
def grid_world(n: int, rng, spacing: float = 2.0) -> np.ndarray:
    """n landmarks on a jittered grid (good, non-collinear configurations)."""
    k = int(math.ceil(math.sqrt(n)))
    ij = np.array([(i, j) for i in range(k) for j in range(k)][:n], dtype=float)
    pts = ij * spacing + rng.uniform(-0.3, 0.3, ij.shape) * spacing
    pts[:, 0] += 0.5 * spacing * (ij[:, 1] % 2)
    return pts - pts.mean(axis=0)


def sightings_of(world: np.ndarray, robot: np.ndarray, heading: float, codes, rng,
                 sd: float = 0.10, sh: float = math.radians(3.0), noise: float = 0.3,
                 absolute: float | None = None) -> dict:
    """Fuzzy sightings (codes i + 1) of world points from the robot's pose.

    ``sd`` relative distance and ``sh`` heading support half-widths, or, with
    ``absolute``, half-widths of that many metres both ways (sd = sh = a / r)."""
    out = {}
    c, s = math.cos(-heading), math.sin(-heading)
    for i in codes:
        dx, dy = world[i] - robot
        x, y = c * dx - s * dy, s * dx + c * dy
        r = math.hypot(x, y)
        if absolute is not None:
            sd = sh = min(absolute / max(r, 1e-9), 0.5)
        out[i + 1] = noisy_sighting(r, math.atan2(y, x), sd, sh, rng, noise)
    return out


def speed(n: int, updates: int = 5, seed: int = 2, absolute: float | None = 0.2) -> dict:
    """update_ms and propagate_ms for n landmarks (see module doc)."""
    from services.map_manager.mapcore import MapCore

    rng = np.random.default_rng(seed)
    world = grid_world(n, rng)
    robot = np.array([0.3, 0.2])
    heading = 0.1
    m = MapCore()
    t0 = time.perf_counter()
    m.update(sightings_of(world, robot, heading, range(n), rng, absolute=absolute))
    build_ms = 1e3 * (time.perf_counter() - t0)
    times = []
    for _ in range(updates):
        robot = robot + rng.uniform(-0.2, 0.2, 2)
        heading += rng.uniform(-0.1, 0.1)
        s = sightings_of(world, robot, heading, range(n), rng, absolute=absolute)
        t0 = time.perf_counter()
        m.update(s)
        times.append(1e3 * (time.perf_counter() - t0))
    # full propagation from one region's three landmarks
    reg = min(m.tri.triangles(), key=lambda t: sum(math.hypot(*world[c - 1]) for c in t))
    s = sightings_of(world, robot, heading, [c - 1 for c in reg], rng, absolute=absolute)
    net = m.net
    prop = []
    for _ in range(3):
        net.activate(s)
        t0 = time.perf_counter()
        rounds = net.propagate()
        prop.append(1e3 * (time.perf_counter() - t0))
    located = int(np.sum(net.located_mask()))
    return {"build_ms": build_ms, "update_ms": float(np.median(times)), "update_ms_max": float(max(times)),
            "propagate_ms": float(np.median(prop)), "propagate_rounds": rounds, "propagate_located": located,
            "beta_units": net.n_units, "regions": len(m.tri.tris), "rebuilds": m.counters["rebuilds"],
            "repairs": m.counters["repairs"], "updates": updates}


def run_bench(quick: bool = False) -> dict:
    """All figures of ``qnav bench map``.  ``quick`` uses fewer trials,
    samples and repetitions (the same sizes)."""
    res = tightness(trials=40 if quick else 300, samples=4000 if quick else 20000)
    res["update_ms"], res["propagate_ms"], res["detail"] = {}, {}, {}
    for n in SIZES:
        sp = speed(n, updates=(3 if quick else 8) if n >= 1000 else (5 if quick else 20))
        res["update_ms"][str(n)] = sp["update_ms"]
        res["propagate_ms"][str(n)] = sp["propagate_ms"]
        res["detail"][str(n)] = sp
    return res


if __name__ == "__main__":  # pragma: no cover
    import json
    import sys

    print(json.dumps(run_bench(quick="--quick" in sys.argv), indent=2))
