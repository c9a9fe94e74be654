"""Plots of one trial, for experiments (matplotlib, Agg backend, PNG).

:func:`collect` re-runs a trial in-process with bus taps and keeps what the
plots need: the Target Tracker's belief (``target_tracker/tracking``), every
bid (``*/nav_bid`` and ``*/bid``), the Coordinator's decisions and the last
``map_manager/snapshot``; through ``on_build`` it also keeps the referee,
whose driver holds the true trajectory.  :func:`plot_trial` then draws

1. ``*_map.png``: the true trajectory over the scenario (landmarks as boxes
   with their codes, obstacles, walls, start and target) with the final
   topological map: its regions as triangles between the true landmark
   positions and its blocked edges (like the paper's Fig. 23);
2. ``*_target.png``: the believed distance and heading of the target over
   time, the distance with its 70% alpha-cut, against the truth computed
   from the trajectory;
3. ``*_bids.png``: the bids of every agent over time for motion and for the
   camera, and the Coordinator's winners.

matplotlib is imported here only, and lazily.
"""
from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass, field
from typing import Any

from services.core.robot import STEP_S

AGENT_COLORS = {"target_tracker": "tab:blue", "risk_manager": "tab:green", "rescuer": "tab:red",
                "pilot": "tab:orange", "teleop": "tab:purple"}
ABBREV = {"target_tracker": "TT", "rescuer": "RE", "pilot": "PS", "risk_manager": "RM"}


@dataclass
class TrialData:
    scenario: Any
    start: int
    seed: int
    record: dict | None = None
    referee: Any = None
    tracking: list[dict] = field(default_factory=list)   # t, target, heading, distance cut/mid, at_target, imp
    bids: list[dict] = field(default_factory=list)       # t, agent, resource, value, level
    decisions: list[dict] = field(default_factory=list)  # t, resource, winner
    snapshot: Any = None

    @property
    def trajectory(self) -> list[tuple[float, float, float]]:
        return list(self.referee.driver.trajectory) if self.referee is not None else []


def collect(scenario, start: int, seed: int, max_time: float = 120.0, params: dict | None = None,
            timeout: float | None = None) -> TrialData:
    """Run the trial in-process and keep what the plots need."""
    from schemas.messages import Bid, Decision, MapSnapshot, TargetStatus
    from services.core.fuzzy import Fuzzy
    from sim.scenario import load_scenario
    from services.launch.trial import run_trial

    if isinstance(scenario, str):
        scenario = load_scenario(scenario)
    data = TrialData(scenario, start, seed)

    def on_tracking(k, p, a):
        m = TargetStatus.model_validate_json(p)
        row = {"t": m.stamp, "target": m.target.model_dump() if m.target is not None else None,
               "heading": m.heading, "at_target": m.at_target, "imprecision": m.imprecision,
               "d_mid": None, "d_lo": None, "d_hi": None}
        if m.distance is not None:
            f = Fuzzy.from_msg(m.distance)
            row["d_lo"], row["d_hi"] = f.cut(0.7)
            row["d_mid"] = f.mid
        data.tracking.append(row)

    def on_bid(k, p, a):
        m = Bid.model_validate_json(p)
        agent = m.origin or m.bidder
        level = "nav" if k.endswith("/nav_bid") else "robot"
        if level == "robot" and m.bidder == "communicator":
            return  # a forwarded navigation bid: already seen on nav_bid
        data.bids.append({"t": m.stamp, "agent": agent, "resource": m.resource, "value": m.value, "level": level})

    def on_decision(k, p, a):
        m = Decision.model_validate_json(p)
        winner = m.origin if m.winner == "communicator" and m.origin else m.winner
        data.decisions.append({"t": m.stamp, "resource": m.resource, "winner": winner})

    def on_snapshot(k, p, a):
        data.snapshot = MapSnapshot.model_validate_json(p)

    taps = [("qnav/*/target_tracker/tracking", on_tracking), ("qnav/*/*/nav_bid", on_bid),
            ("qnav/*/*/bid", on_bid), ("qnav/*/coordinator/decision", on_decision),
            ("qnav/*/map_manager/snapshot", on_snapshot)]
    data.record = run_trial(scenario, start=start, seed=seed, mode="inproc", max_time=max_time, params=params,
                            timeout=timeout, taps=taps, on_build=lambda ref: setattr(data, "referee", ref))
    return data


# ---------------------------------------------------------------- truth
def true_target_point(scenario, target: dict | None) -> tuple[float, float] | None:
    """Where the tracked target truly is: a landmark's centre, or an edge's
    midpoint."""
    if not target:
        return None
    try:
        if target.get("kind") == "landmark":
            lm = scenario.landmark(int(target["code"]))
            return (lm.x, lm.y)
        if target.get("kind") == "edge":
            a, b = scenario.landmark(int(target["left"])), scenario.landmark(int(target["right"]))
            return (0.5 * (a.x + b.x), 0.5 * (a.y + b.y))
    except KeyError:
        return None
    return None


def truth_at(traj, t: float, dt: float, point) -> tuple[float, float] | None:
    """True (distance, egocentric heading) of ``point`` at time ``t``."""
    if point is None or not traj:
        return None
    i = max(0, min(len(traj) - 1, int(round(t / dt))))
    x, y, yaw = traj[i]
    d = math.hypot(point[0] - x, point[1] - y)
    h = math.atan2(point[1] - y, point[0] - x) - yaw
    h = (h + math.pi) % (2 * math.pi) - math.pi
    return d, h


def _target_label(target: dict | None) -> str:
    if not target:
        return "none"
    return f"landmark {target['code']}" if target.get("kind") == "landmark" else f"edge {target['left']}-{target['right']}"


# ---------------------------------------------------------------- plots
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_map(data: TrialData, path: str) -> str:
    plt = _plt()
    from matplotlib.patches import Polygon, Rectangle

    sc = data.scenario
    fig, ax = plt.subplots(figsize=(8, 8 * sc.arena.height / sc.arena.width + 0.6))
    ax.add_patch(Rectangle((0, 0), sc.arena.width, sc.arena.height, fill=False, lw=2, ec="black"))
    pos = {lm.code: (lm.x, lm.y) for lm in sc.landmarks}
    snap = data.snapshot
    if snap is not None:
        for tri in snap.regions:
            if all(c in pos for c in tri):
                ax.add_patch(Polygon([pos[c] for c in tri], closed=True, fc="tab:cyan", alpha=0.12, ec="tab:cyan",
                                     lw=1.0, zorder=1))
        for a, b in snap.blocked:
            if a in pos and b in pos:
                ax.plot([pos[a][0], pos[b][0]], [pos[a][1], pos[b][1]], color="red", lw=3, alpha=0.7, zorder=2,
                        solid_capstyle="round")
    for w in sc.walls:
        ax.add_patch(Polygon(w.corners(), closed=True, fc="dimgray", ec="black", zorder=3))
    for b in sc.boxes:
        ax.add_patch(Polygon(b.corners(), closed=True, fc="silver", ec="black", hatch="//", zorder=3))
    for lm in sc.landmarks:
        tgt = lm.code == sc.target
        ax.add_patch(Polygon(lm.corners(), closed=True, fc="gold" if tgt else "wheat", ec="black", zorder=4))
        ax.text(lm.x, lm.y, str(lm.code), ha="center", va="center", fontsize=8 if not tgt else 10,
                weight="bold" if tgt else None, zorder=5)
    traj = data.trajectory
    if traj:
        xs, ys = [p[0] for p in traj], [p[1] for p in traj]
        ax.plot(xs, ys, color="tab:blue", lw=1.5, zorder=6, label="true trajectory")
        x0, y0, a0 = traj[0]
        ax.plot([x0], [y0], "o", color="green", ms=8, zorder=7, label="start")
        ax.arrow(x0, y0, 0.4 * math.cos(a0), 0.4 * math.sin(a0), width=0.03, color="green", zorder=7)
        ax.plot([xs[-1]], [ys[-1]], "s", color="tab:blue", ms=7, zorder=7, label="end")
    ax.plot([], [], color="red", lw=3, alpha=0.7, label="blocked edge (map)")
    ax.add_patch(Polygon([[0, 0]], fc="tab:cyan", alpha=0.12, ec="tab:cyan", label="map region"))
    rec = data.record or {}
    outcome = "reached" if rec.get("reached") else f"failed: {rec.get('failure')}"
    ax.set_title(f"{sc.name} start {data.start} seed {data.seed}: {outcome}, "
                 f"{rec.get('sim_time_s', 0):.0f} s, path {rec.get('path_length_m', 0):.1f} m, "
                 f"d.t. {rec.get('diverting_targets', 0)}", fontsize=10)
    ax.set_xlim(-0.2, sc.arena.width + 0.2)
    ax.set_ylim(-0.2, sc.arena.height + 0.2)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.legend(loc="upper left", fontsize=7, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_target(data: TrialData, path: str, dt: float = STEP_S) -> str:
    plt = _plt()

    traj = data.trajectory
    rows = data.tracking
    fig, (ad, ah) = plt.subplots(2, 1, figsize=(10, 6), sharex=True)
    t = [r["t"] for r in rows]
    # the belief
    dm = [r["d_mid"] if r["d_mid"] is not None else math.nan for r in rows]
    dlo = [r["d_lo"] if r["d_lo"] is not None else math.nan for r in rows]
    dhi = [r["d_hi"] if r["d_hi"] is not None else math.nan for r in rows]
    hd = [math.degrees(r["heading"]) if r["heading"] is not None else math.nan for r in rows]
    ad.fill_between(t, dlo, dhi, color="tab:blue", alpha=0.25, lw=0, label="believed, 70% alpha-cut")
    ad.plot(t, dm, color="tab:blue", lw=1, label="believed (mid)")
    ah.plot(t, hd, color="tab:blue", lw=1, label="believed")
    # the truth of whatever target was tracked at that time
    td, th = [], []
    for r in rows:
        tr = truth_at(traj, r["t"], dt, true_target_point(data.scenario, r["target"]))
        td.append(tr[0] if tr else math.nan)
        th.append(math.degrees(tr[1]) if tr else math.nan)
    ad.plot(t, td, color="black", lw=1.2, ls="--", label="true (to the box centre)")
    ah.plot(t, th, color="black", lw=1.2, ls="--", label="true")
    # target changes (diverting targets)
    prev, n = object(), 0
    for r in rows:
        lab = _target_label(r["target"])
        if lab != prev:
            for ax in (ad, ah):
                ax.axvline(r["t"], color="gray", lw=0.6, ls=":")
            ad.text(r["t"], 1.0 + 0.07 * (n % 2), " " + lab, transform=ad.get_xaxis_transform(), fontsize=7,
                    va="bottom", color="dimgray")
            prev, n = lab, n + 1
    goal = data.scenario.target
    arr = [r["t"] for r in rows if r["at_target"] and r["target"] and r["target"].get("kind") == "landmark"
           and r["target"].get("code") == goal]
    if arr:
        ad.axvline(arr[0], color="green", lw=1, label=f"at-target declared (landmark {goal})")
    ad.set_ylabel("target distance (m)")
    ah.set_ylabel("target heading (deg, egocentric)")
    ah.set_xlabel("simulated time (s)")
    ad.legend(loc="upper right", fontsize=7)
    ah.legend(loc="upper right", fontsize=7)
    ad.set_title(f"{data.scenario.name} start {data.start} seed {data.seed}: the Target Tracker's belief "
                 f"(heading travels crisp) against the truth", fontsize=10, pad=22)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_bids(data: TrialData, path: str) -> str:
    plt = _plt()

    fig, axes = plt.subplots(4, 1, figsize=(11, 8), sharex=True, gridspec_kw={"height_ratios": [3, 0.6, 3, 0.6]})
    tmax = max([b["t"] for b in data.bids] + [d["t"] for d in data.decisions] + [1.0])
    for i, res in enumerate(("motion", "camera")):
        ax, aw = axes[2 * i], axes[2 * i + 1]
        agents = sorted({b["agent"] for b in data.bids if b["resource"] == res})
        for agent in agents:
            pts = [(b["t"], b["value"]) for b in data.bids if b["resource"] == res and b["agent"] == agent]
            ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=4, color=AGENT_COLORS.get(agent),
                       label=f"{ABBREV.get(agent, agent)} ({agent})")
        ax.set_ylim(-0.02, 1.02)
        ax.set_ylabel(f"{res} bid")
        ax.legend(loc="upper right", fontsize=7, markerscale=3, ncol=len(agents) or 1)
        # winners as a strip: one bar per decision, coloured by the winning agent
        decs = sorted((d for d in data.decisions if d["resource"] == res), key=lambda d: d["t"])
        spans: dict[str, list[tuple[float, float]]] = {}
        for j, d in enumerate(decs):
            if d["winner"] is None:
                continue
            t1 = decs[j + 1]["t"] if j + 1 < len(decs) else d["t"] + STEP_S
            spans.setdefault(d["winner"], []).append((d["t"], max(1e-3, t1 - d["t"])))
        for agent, sp in spans.items():
            aw.broken_barh(sp, (0, 1), color=AGENT_COLORS.get(agent, "gray"))
        aw.set_yticks([])
        aw.set_ylabel("winner", rotation=0, ha="right", va="center", fontsize=8)
        aw.set_xlim(0, tmax)
    axes[-1].set_xlabel("simulated time (s)")
    axes[0].set_title(f"{data.scenario.name} start {data.start} seed {data.seed}: bids and the Coordinator's "
                      f"winners", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


_PLOT_NAME = re.compile(r"^(?P<scenario>.+)_s(?P<start>\d+)_(?P<seed>\d+)_(?:map|target|bids)\.png$")


def trial_of_plot(path: str) -> tuple[str, int, int] | None:
    """The (scenario, start, seed) a plot file of :func:`plot_trial` shows, from its name."""
    m = _PLOT_NAME.match(os.path.basename(path))
    return None if m is None else (m["scenario"], int(m["start"]), int(m["seed"]))


def plot_trial(scenario, start: int, seed: int, out_dir: str, max_time: float = 120.0,
               params: dict | None = None, record: dict | None = None, timeout: float | None = None) -> list[str]:
    """Re-run a trial in-process and write its three plots; returns their
    paths.  ``record`` (from the experiment) is checked against the re-run's
    trajectory hash: a lockstep trial is deterministic."""
    data = collect(scenario, start, seed, max_time=max_time, params=params, timeout=timeout)
    if record is not None and record.get("trajectory_sha256") and data.record is not None \
            and record["trajectory_sha256"] != data.record["trajectory_sha256"]:
        import sys

        sys.stderr.write(f"warning: the re-run of {data.scenario.name} start {start} seed {seed} took another "
                         f"trajectory than the recorded trial; the plots show the re-run\n")
    os.makedirs(out_dir, exist_ok=True)
    stem = os.path.join(out_dir, f"{data.scenario.name}_s{start}_{seed}")
    return [plot_map(data, stem + "_map.png"), plot_target(data, stem + "_target.png"),
            plot_bids(data, stem + "_bids.png")]
