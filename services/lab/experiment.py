"""Experiments: many trials, their summary and the paper's Table 1.

``qnav experiment SCENARIO...`` runs N trials from every start of every
scenario, in worker processes (spawned, never forked: a forked Zenoh session
hangs), or with ``--cluster`` on a Dask cluster's workers
(:mod:`services.lab.cluster`; the same records), and writes into its output
directory:

* ``trials.jsonl``: one trial record (as ``qnav run --json`` prints it, plus
  ``trial``, the trial's index) a line, appended as each trial finishes, so an
  interrupted experiment keeps its work and ``--resume`` finishes it;
* ``summary.json``: per scenario class and per scenario, the statistics of
  the paper's section 7 (success rate, the "#d.t." histogram, the winning
  bids per agent in percent, failures by cause, median time and path);
* ``table.md``: the measured Table 1 next to the paper's, with a generated
  paragraph per class on where they differ;
* ``experiment.json``: the experiment's settings;
* ``plots/``: PNG plots of a few sampled trials (see :mod:`services.lab.plots`).

Trial seeds come from the experiment seed, the scenario's name, the start
and the trial's index (:func:`trial_seed`), so the whole experiment is
reproducible and a resumed one runs exactly the trials that are missing.
"""
from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import os
import random
import statistics
import sys
import threading
import time
import traceback
from collections import Counter
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, TextIO

from services.runtime.errors import QnavError

# agent name -> the paper's abbreviation (Table 1)
ABBREV = {"target_tracker": "TT", "rescuer": "RE", "pilot": "PS", "risk_manager": "RM"}
# Table 1's columns
MOTION_COLS = ("TT", "RE", "PS")
CAMERA_COLS = ("TT", "RM", "RE", "PS")

# The paper's Table 1 (section 7.1): success rate in percent, the "#d.t."
# column as percent of trials per number of diverting targets, and the
# winning bids in percent.
PAPER_TABLE1: dict[str, dict[str, Any]] = {
    "1": {"success": 100, "dt": {"0": 100}, "motion": {"TT": 100, "RE": 0, "PS": 0},
          "camera": {"TT": 0, "RM": 54, "RE": 0, "PS": 46}},
    "2": {"success": 100, "dt": {"0": 100}, "motion": {"TT": 79, "RE": 0, "PS": 21},
          "camera": {"TT": 0, "RM": 66, "RE": 0, "PS": 34}},
    "3": {"success": 85, "dt": {"0": 100}, "motion": {"TT": 78, "RE": 0, "PS": 22},
          "camera": {"TT": 0, "RM": 56, "RE": 0, "PS": 44}},
    "4": {"success": 85, "dt": {"0": 25, "1": 55, "2": 20}, "motion": {"TT": 71, "RE": 1, "PS": 28},
          "camera": {"TT": 1, "RM": 52, "RE": 0, "PS": 47}},
}

FAILURE_WORDS = {
    "timeout": "the time ran out before the Target Tracker declared arrival",
    "false_arrival": "the Target Tracker declared arrival farther than 0.6 m from the target (the paper's failure)",
    "aborted": "the trial did not finish (wall-clock timeout or a service stopped)",
    "error": "the trial raised an exception",
}


# --------------------------------------------------------------------- plan
def trial_seed(seed: int, scenario: str, start: int, index: int) -> int:
    """The seed of one trial, derived from the experiment's seed."""
    h = hashlib.sha256(f"qnav-experiment/{seed}/{scenario}/{start}/{index}".encode()).digest()
    return int.from_bytes(h[:4], "big") & 0x7FFFFFFF


@dataclass(frozen=True)
class Job:
    path: str
    scenario: str
    scenario_class: int | None
    start: int
    trial: int
    seed: int
    # the scenario file's text, which the trial runs: a cluster's worker needs no copy of the file
    text: str | None = field(default=None, repr=False, compare=False)

    @property
    def key(self) -> tuple[str, int, int]:
        return (self.scenario, self.start, self.seed)


def plan(paths: Iterable[str], trials: int, seed: int) -> list[Job]:
    """Every trial of an experiment: ``trials`` from every start of every
    scenario, interleaved so that an early stop has some of each."""
    from services.runtime import files
    from sim.scenario import ScenarioError, parse_scenario

    per: list[list[Job]] = []
    names: set[str] = set()
    for path in paths:
        try:  # load_scenario's way, keeping the text for the jobs
            text = files.read_text(path)
        except files.FileProblem as e:
            raise ScenarioError(str(Path(path)), [("", e.reason, e.line)]) from None
        sc = parse_scenario(text, source=str(Path(path)))
        if sc.name in names:
            raise ValueError(f"{path}: scenario name {sc.name!r} appears twice in this experiment")
        names.add(sc.name)
        for s in range(len(sc.starts)):
            per.append([Job(os.path.abspath(path), sc.name, sc.scenario_class, s, i, trial_seed(seed, sc.name, s, i),
                            text) for i in range(trials)])
    out: list[Job] = []
    for i in range(trials):
        out.extend(jobs[i] for jobs in per)
    return out


# ----------------------------------------------------------------- records
def read_jsonl(path: str) -> list[dict]:
    """The objects of a JSON-lines file ([] when there is none); a torn last
    line (an interrupted write) is skipped."""
    out: list[dict] = []
    if not os.path.exists(path):
        return out
    with open(path) as f:
        for line in f:
            line = line.strip()
            if not line:
                continue
            try:
                obj = json.loads(line)
            except json.JSONDecodeError:
                continue
            if isinstance(obj, dict):
                out.append(obj)
    return out


def read_records(path: str) -> list[dict]:
    """The trial records of a trials.jsonl (see :func:`read_jsonl`)."""
    return [r for r in read_jsonl(path) if {"scenario", "start", "seed"} <= r.keys()]


def record_key(rec: dict) -> tuple[str, int, int]:
    return (rec["scenario"], int(rec["start"]), int(rec["seed"]))


def _error_record(job: Job, mode: str, wall: float, err: str) -> dict:
    return {"scenario": job.scenario, "class": job.scenario_class, "start": job.start, "seed": job.seed,
            "mode": mode, "reached": False, "failure": "error", "sim_time_s": 0.0, "wall_time_s": round(wall, 3),
            "path_length_m": 0.0, "final_distance_m": None, "collisions": 0, "target_bumps": 0,
            "diverting_targets": 0, "optimal_path_m": None, "path_ratio": None,
            "winning_bids": {"motion": {}, "camera": {}}, "trajectory_sha256": None, "error": err}


def run_job(job: Job, mode: str, max_time: float, params: dict | None, timeout: float | None) -> dict:
    """One trial (in a worker process); an exception becomes a failed record."""
    import logging

    from services.launch.trial import run_trial
    from sim.scenario import parse_scenario

    logging.getLogger().setLevel(logging.ERROR)
    t0 = time.monotonic()
    try:
        scenario = job.path if job.text is None else parse_scenario(job.text, source=job.path)
        rec = run_trial(scenario, start=job.start, seed=job.seed, mode=mode, max_time=max_time, params=params,
                        timeout=timeout)
    except Exception as e:  # the experiment goes on; the record says what happened
        tb = traceback.format_exc(limit=3)
        rec = _error_record(job, mode, time.monotonic() - t0, f"{type(e).__name__}: {e}\n{tb}")
    rec["trial"] = job.trial
    return rec


_STOP = None       # the parent's "stop" event, in a worker
_PARENT = None     # the parent's pid, in a worker


def _worker_signals() -> None:
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle

    def _term(signum, frame):
        raise SystemExit(128 + signum)

    signal.signal(signal.SIGTERM, _term)


def _worker_init(stop=None) -> None:
    """A worker ignores Ctrl-C and leaves on SIGTERM.  A Zenoh trial's Host
    takes SIGTERM over while it runs, to stop its router and services; the
    worker then leaves after the trial when the parent has set ``stop`` or
    has gone."""
    global _STOP, _PARENT
    _STOP, _PARENT = stop, os.getppid()
    _worker_signals()


def _worker(args: tuple) -> dict:
    """A trial in a worker: a local pool's process (after :func:`_worker_init`) or a cluster's (a thread of a
    Dask worker: signals are not its to set, and it has no parent to watch)."""
    try:
        return run_job(*args)
    finally:
        if threading.current_thread() is threading.main_thread():
            _worker_signals()  # the Host may have replaced them
        if (_STOP is not None and _STOP.is_set()) or (_PARENT is not None and os.getppid() != _PARENT):
            os._exit(1)


# ----------------------------------------------------------------- progress
class Progress:
    """A one-line progress bar with an estimate of the time left, on stderr
    (a line per tenth of the work when stderr is not a terminal)."""

    def __init__(self, total: int, done: int = 0, stream: TextIO | None = None, width: int = 28) -> None:
        self.total, self.done0, self.done = total, done, done
        self.ok = 0
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.width = width
        self.t0 = time.monotonic()
        self.last_tenth = -1

    @staticmethod
    def _fmt(s: float) -> str:
        s = int(round(s))
        return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"

    def line(self) -> str:
        frac = self.done / self.total if self.total else 1.0
        fill = int(round(frac * self.width))
        el = time.monotonic() - self.t0
        ran = self.done - self.done0
        eta = "--:--" if ran == 0 else self._fmt(el / ran * (self.total - self.done))
        return (f"[{'#' * fill}{'.' * (self.width - fill)}] {self.done}/{self.total} {frac:4.0%} "
                f"elapsed {self._fmt(el)} ETA {eta}  reached {self.ok}/{ran}")

    def update(self, rec: dict | None = None) -> None:
        if rec is not None:
            self.done += 1
            self.ok += bool(rec.get("reached"))
        if self.tty:
            self.stream.write("\r" + self.line())
            self.stream.flush()
        else:
            tenth = int(10 * self.done / self.total) if self.total else 10
            if tenth != self.last_tenth:
                self.last_tenth = tenth
                self.stream.write(self.line() + "\n")
                self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")
            self.stream.flush()


# ------------------------------------------------------------------ running
def lost_record(args: tuple, exc: BaseException) -> dict:
    """The record of a trial whose cluster workers all died under it (``args``: :func:`run_job`'s)."""
    job, mode = args[0], args[1]
    rec = _error_record(job, mode, 0.0, f"{type(exc).__name__}: every worker that ran this trial died "
                                        f"({exc})")
    rec["trial"] = job.trial
    return rec


def run_trials(jobs: list[Job], out_path: str, *, mode: str = "inproc", workers: int | None = None,
               max_time: float = 120.0, params: dict | None = None, timeout: float | None = None,
               progress: Progress | None = None, cluster=None) -> list[dict]:
    """Run ``jobs`` in ``workers`` spawned processes, or on the Dask
    scheduler at ``cluster`` (an address or a :class:`~services.lab.cluster.ClusterPool`), appending each
    record to ``out_path`` as it finishes; returns the new records."""
    workers = max(1, min(workers or os.cpu_count() or 1, len(jobs) or 1))
    new: list[dict] = []
    if not jobs:
        return new
    args = [(j, mode, max_time, params, timeout) for j in jobs]
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    with open(out_path, "a") as f, _pool(ctx, workers, stop, cluster) as pool:
        results = (pool.imap_unordered(_worker, args, lost=lost_record) if cluster
                   else pool.imap_unordered(_worker, args))
        for rec in results:
            f.write(json.dumps(rec) + "\n")
            f.flush()
            os.fsync(f.fileno())
            new.append(rec)
            if progress is not None:
                progress.update(rec)
    return new


@contextmanager
def _pool(ctx, workers: int, stop, cluster=None):
    """A pool of spawned workers that, when the work is done, is closed and
    joined (the workers leave by themselves); only on an error or Ctrl-C is it
    terminated, after ``stop`` tells Zenoh trials to stop their processes.
    (``with Pool()`` terminates on every exit: a worker signalled while it
    was leaving could hang the experiment at its very end.)  With
    ``cluster``, the Dask scheduler there instead (terminate: its futures
    cancelled)."""
    if isinstance(cluster, str):
        from services.lab.cluster import ClusterPool

        pool = ClusterPool(cluster, what="qnav experiment")
    elif cluster is not None:  # a ClusterPool already connected
        pool = cluster
    else:
        pool = ctx.Pool(workers, initializer=_worker_init, initargs=(stop,))
    try:
        yield pool
    except BaseException:
        stop.set()
        pool.terminate()
        raise
    else:
        pool.close()
    finally:
        pool.join()


# ------------------------------------------------------------------ summary
def _median(xs: list[float]) -> float | None:
    xs = [x for x in xs if x is not None]
    return round(statistics.median(xs), 3) if xs else None


def _shares(counts: Counter, cols: tuple[str, ...]) -> dict[str, float]:
    total = sum(counts.values())
    out = {c: round(100.0 * counts.get(c, 0) / total, 1) if total else 0.0 for c in cols}
    other = total - sum(counts.get(c, 0) for c in cols)
    if other:
        out["other"] = round(100.0 * other / total, 1)
    return out


def summarise_records(records: list[dict]) -> dict:
    """One summary entry (of a class or a scenario) from its trial records."""
    n = len(records)
    ok = sum(bool(r.get("reached")) for r in records)
    dt = Counter(int(r.get("diverting_targets") or 0) for r in records)
    wins = {"motion": Counter(), "camera": Counter()}
    for r in records:
        for res, by_agent in (r.get("winning_bids") or {}).items():
            if res in wins:
                for agent, k in by_agent.items():
                    wins[res][ABBREV.get(agent, agent)] += int(k)
    failures = Counter(r.get("failure") or "unknown" for r in records if not r.get("reached"))
    factors = [r["sim_time_s"] / r["wall_time_s"] for r in records
               if r.get("wall_time_s") and r.get("sim_time_s") and r.get("failure") != "error"]
    return {
        "trials": n,
        "successes": ok,
        "success_rate": round(ok / n, 4) if n else None,
        "diverting_targets": {str(k): dt[k] for k in sorted(dt)},
        "winning_bids": {"motion": _shares(wins["motion"], MOTION_COLS),
                         "camera": _shares(wins["camera"], CAMERA_COLS)},
        "winning_bid_counts": {res: {a: c[a] for a in sorted(c)} for res, c in wins.items()},
        "failures": {k: failures[k] for k in sorted(failures)},
        "sim_time_s": _median([r.get("sim_time_s") for r in records]),
        "sim_time_s_reached": _median([r.get("sim_time_s") for r in records if r.get("reached")]),
        "path_length_m": _median([r.get("path_length_m") for r in records]),
        # efficiency, from the referee's truth (issue 12): path over the shortest free path, bumps
        "optimal_path_m": _median([r.get("optimal_path_m") for r in records]),
        "path_ratio": _median([r.get("path_ratio") for r in records]),
        "path_ratio_reached": _median([r.get("path_ratio") for r in records if r.get("reached")]),
        "collisions": _median([r.get("collisions") for r in records]),
        "other_bumps": _median([None if r.get("collisions") is None or r.get("target_bumps") is None
                                else r["collisions"] - r["target_bumps"] for r in records]),
        "target_bumps": _median([r.get("target_bumps") for r in records]),
        "median_diverting_targets": _median([r.get("diverting_targets") for r in records]),
        "timeouts_within_1m": sum(1 for r in records if r.get("failure") == "timeout"
                                  and r.get("final_distance_m") is not None and r["final_distance_m"] <= 1.0),
        "false_arrivals": sum(1 for r in records if r.get("failure") == "false_arrival"),
        "realtime_factor": _median(factors),
    }


def class_name(rec: dict) -> str:
    c = rec.get("class")
    return str(c) if c is not None else "none"


def summarise(records: list[dict]) -> dict:
    """``{"classes": {"1": entry, ...}, "scenarios": {name: entry, ...}}``."""
    by_class: dict[str, list[dict]] = {}
    by_scn: dict[str, list[dict]] = {}
    for r in records:
        by_class.setdefault(class_name(r), []).append(r)
        by_scn.setdefault(r["scenario"], []).append(r)

    def order(k: str) -> tuple:
        return (0, int(k)) if k.isdigit() else (1, k)

    return {"classes": {k: summarise_records(by_class[k]) for k in sorted(by_class, key=order)},
            "scenarios": {k: dict(summarise_records(by_scn[k]), **{"class": by_scn[k][0].get("class")})
                          for k in sorted(by_scn)}}


# -------------------------------------------------------------------- table
def dt_cell(hist: dict[str, int]) -> str:
    """The paper's "#d.t." notation: "0" when no trial needed one, else
    "k:percent" per number of diverting targets."""
    n = sum(hist.values())
    if not n:
        return "-"
    if set(hist) == {"0"}:
        return "0"
    return " ".join(f"{k}:{round(100.0 * v / n):.0f}" for k, v in sorted(hist.items(), key=lambda kv: int(kv[0])))


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{x:.0f}"


def table_rows(summary: dict) -> list[str]:
    head = ("| class | source | trials | success (%) | #d.t. | move TT | move RE | move PS "
            "| look TT | look RM | look RE | look PS |")
    rows = [head, "|" + "---|" * 12]
    classes = summary.get("classes", {})
    for c in sorted(set(classes) | set(PAPER_TABLE1), key=lambda k: (0, int(k)) if k.isdigit() else (1, k)):
        e = classes.get(c)
        if e is not None:
            wm, wc = e["winning_bids"]["motion"], e["winning_bids"]["camera"]
            rows.append(f"| {c} | measured | {e['trials']} | {_pct(100 * e['success_rate'])} | "
                        f"{dt_cell(e['diverting_targets'])} | "
                        + " | ".join(_pct(wm[k]) for k in MOTION_COLS) + " | "
                        + " | ".join(_pct(wc[k]) for k in CAMERA_COLS) + " |")
        p = PAPER_TABLE1.get(c)
        if p is not None:
            dt = "0" if set(p["dt"]) == {"0"} else " ".join(f"{k}:{v}" for k, v in p["dt"].items())
            rows.append(f"| {c} | paper | 20 per start | {p['success']} | {dt} | "
                        + " | ".join(str(p["motion"][k]) for k in MOTION_COLS) + " | "
                        + " | ".join(str(p["camera"][k]) for k in CAMERA_COLS) + " |")
    return rows


NAMES = {"TT": "the Target Tracker", "RE": "the Rescuer", "PS": "the Pilot", "RM": "the Risk Manager"}


def explain_class(c: str, e: dict, threshold: float = 10.0) -> str:
    """A generated paragraph on where a measured class differs from the paper."""
    p = PAPER_TABLE1.get(c)
    n = e["trials"]
    s = []
    succ = 100.0 * (e["success_rate"] or 0.0)
    fails = e["failures"]
    if p is None:
        s.append(f"The paper has no class {c}; {e['successes']} of {n} trials reached the target ({succ:.0f}%).")
    else:
        cmp = "as in the paper" if abs(succ - p["success"]) < 5 else \
            f"against the paper's {p['success']}%"
        s.append(f"{e['successes']} of {n} trials reached the target ({succ:.0f}%, {cmp}).")
    if fails:
        parts = [f"{k} in {v} ({FAILURE_WORDS.get(k, k)})" for k, v in fails.items()]
        s.append("Failures: " + "; ".join(parts) + ".")
        if p is not None and p["success"] < 100 and "false_arrival" not in fails:
            s.append("No trial failed the paper's way (a false arrival); the failures here are of other kinds.")
    elif p is not None and p["success"] < 100:
        s.append("No trial failed, where the paper lost some to false arrivals.")
    if p is not None:
        dt, pdt = dt_cell(e["diverting_targets"]), ("0" if set(p["dt"]) == {"0"}
                                                     else " ".join(f"{k}:{v}" for k, v in p["dt"].items()))
        if dt != pdt:
            mx = max((int(k) for k in e["diverting_targets"]), default=0)
            s.append(f"Diverting targets (#d.t., % of trials): {dt} here, {pdt} in the paper"
                     + (f"; up to {mx} were computed in one trial." if mx > 2 else "."))
        for res, cols, word in (("motion", MOTION_COLS, "motion"), ("camera", CAMERA_COLS, "camera")):
            got = e["winning_bids"][res]
            diffs = [(k, got[k], p[res][k]) for k in cols if abs(got[k] - p[res][k]) >= threshold]
            if diffs:
                s.append(f"Winning {word} bids differ by {threshold:.0f} points or more for "
                         + ", ".join(f"{NAMES[k]} ({v:.0f}% here, {q}% in the paper)" for k, v, q in diffs) + ".")
            if got.get("other"):
                s.append(f"{got['other']:.0f}% of the {word} bids went to agents the table has no column for.")
        re_m, re_c = e["winning_bids"]["motion"]["RE"], e["winning_bids"]["camera"]["RE"]
        if re_m >= 5 or re_c >= 5:
            s.append(f"The Rescuer wins {re_m:.0f}% of the motion and {re_c:.0f}% of the camera rounds, where the "
                     "paper's Rescuer wins at most 1%: here its wins include the initial scan at the start of "
                     "every trial (section 5.4, turning robot and camera to find the target), and any later "
                     "search for a lost target (the bids plots show when); the paper counts no scan.")
    if e.get("sim_time_s") is not None:
        s.append(f"Median simulated time {e['sim_time_s']:.1f} s"
                 + (f" ({e['sim_time_s_reached']:.1f} s for the trials that reached the target)"
                    if e.get("sim_time_s_reached") is not None else "")
                 + f", median path {e['path_length_m']:.2f} m.")
    return " ".join(s)


MAX_FAILURE_ROWS = 200  # table.md lists at most this many failed trials (summary.json counts them all)


def _num(x) -> str:
    return "-" if x is None else f"{x:g}" if isinstance(x, (int, float)) else str(x)


def _plots_by_trial(plots: list[str]) -> dict[tuple[str, int, int], list[str]]:
    """Plot files by (scenario, start, seed), from their names (see plots.plot_trial)."""
    from services.lab.plots import trial_of_plot

    out: dict[tuple[str, int, int], list[str]] = {}
    for p in plots:
        key = trial_of_plot(p)
        if key is not None:
            out.setdefault(key, []).append(p)
    return out


def render_table(summary: dict, config: dict | None = None, plots: list[str] | None = None,
                 failures: list[dict] | None = None) -> str:
    lines = ["# Measured Table 1", ""]
    if config:
        lines += [f"Scenarios: {', '.join(config.get('scenario_names', []))}; {config.get('trials')} trials per start, "
                  f"experiment seed {config.get('seed')}, mode {config.get('mode')}, "
                  f"at most {config.get('max_time')} simulated seconds per trial.", ""]
        over = config.get("params") or {}
        lines += ["Parameters: " + ("the shipped defaults (services/lab/tuned/report.md says where they come from)." if not over
                                    else "the shipped defaults but " + "; ".join(
                                        f"{s} " + ", ".join(f"{k}={v}" for k, v in sorted(vals.items()))
                                        for s, vals in sorted(over.items())) + "."), ""]
    lines += ["Each class has the measured row and the paper's (Busquets et al., Table 1). Success is the share "
              "of trials in which the Target Tracker declared arrival within 0.6 m of the target. #d.t. gives the "
              "share of trials (%) per number of diverting targets computed; \"0\" means none in any trial. "
              "Winning bids are the share (%) of arbitration rounds each agent won, over all trials, for motion "
              "and for the camera (TT Target Tracker, RE Rescuer, PS Pilot, RM Risk Manager).", ""]
    lines += table_rows(summary)
    lines += ["", "## Efficiency", "", "Medians per class, from the truth: the path over the shortest collision-free "
              "path of the robot's footprint into the success region (`path_ratio`), bumps into anything but the "
              "target and into the target's box, diverting targets; and the counts of timeouts within 1 m of the "
              "target and of false arrivals.", "",
              "| class | trials | path ratio | path ratio (reached) | other bumps | target bumps | diverting targets "
              "| timeouts within 1 m | false arrivals |", "|---|---|---|---|---|---|---|---|---|"]
    for c, e in summary.get("classes", {}).items():
        lines.append(f"| {c} | {e['trials']} | {_num(e.get('path_ratio'))} | {_num(e.get('path_ratio_reached'))} | "
                     f"{_num(e.get('other_bumps'))} | {_num(e.get('target_bumps'))} | "
                     f"{_num(e.get('median_diverting_targets'))} | {e.get('timeouts_within_1m', '-')} | "
                     f"{e.get('false_arrivals', '-')} |")
    failed = sorted((failures or []), key=lambda r: (class_name(r), r["scenario"], r["start"], r.get("trial", 0)))
    lines += ["", "## Failures", ""]
    if not failed:
        lines += ["No trial failed.", ""]
    else:
        plot_of = _plots_by_trial(plots or [])
        lines += [f"{len(failed)} trials failed; the first {min(len(failed), MAX_FAILURE_ROWS)} are listed, with their "
                  "plots where they were drawn (failures are plotted first).", "",
                  "| scenario | class | start | seed | failure | sim time (s) | final distance (m) | bumps | "
                  "diverting targets | plots |", "|---|---|---|---|---|---|---|---|---|---|"]
        for r in failed[:MAX_FAILURE_ROWS]:
            files = plot_of.get((r["scenario"], int(r["start"]), int(r["seed"])), [])
            links = " ".join(f"[{os.path.basename(p).rsplit('_', 1)[-1].removesuffix('.png')}]"
                             f"({os.path.relpath(p, config.get('out', '.')) if config else p})" for p in files) or "-"
            lines.append(f"| {r['scenario']} | {r.get('class')} | {r['start']} | {r['seed']} | {r.get('failure')} | "
                         f"{r.get('sim_time_s')} | {_num(r.get('final_distance_m'))} | {r.get('collisions')} | "
                         f"{r.get('diverting_targets')} | {links} |")
        lines.append("")
    lines += ["", "## Where the measurement differs from the paper", ""]
    for c, e in summary.get("classes", {}).items():
        lines += [f"**Class {c}.** " + explain_class(c, e), ""]
    scn = summary.get("scenarios", {})
    if scn:
        lines += ["## Per scenario", "", "| scenario | class | trials | success (%) | #d.t. | failures | "
                  "median sim time (s) | median path (m) |", "|---|---|---|---|---|---|---|---|"]
        for name, e in scn.items():
            fails = ", ".join(f"{k} {v}" for k, v in e["failures"].items()) or "-"
            lines.append(f"| {name} | {e.get('class')} | {e['trials']} | {_pct(100 * e['success_rate'])} | "
                         f"{dt_cell(e['diverting_targets'])} | {fails} | {e['sim_time_s']} | {e['path_length_m']} |")
        lines.append("")
    if plots:
        lines += ["## Plots", ""] + [f"- [{os.path.basename(p)}]({os.path.relpath(p, config.get('out', '.')) if config else p})"
                                     for p in plots] + [""]
    return "\n".join(lines)


# ----------------------------------------------------------------- the lot
def sample_for_plots(records: list[dict], k: int, seed: int) -> list[dict]:
    """``k`` trials to plot: every failed trial first (by class, then scenario),
    then a sample of the others, one per class in turn, chosen at random (seeded),
    so that a researcher looks at what went wrong before anything else."""
    rng = random.Random(seed)
    ordered = sorted(records, key=lambda r: (class_name(r), r["scenario"], r["start"], r.get("trial", 0)))
    failed = [r for r in ordered if not r.get("reached") and r.get("failure") != "error"]
    out: list[dict] = failed[:k]
    pools: dict[str, list[dict]] = {}
    for r in ordered:
        if r.get("failure") != "error" and r.get("reached"):
            pools.setdefault(class_name(r), []).append(r)
    for p in pools.values():
        rng.shuffle(p)
    while len(out) < k and any(pools.values()):
        for c in sorted(pools):
            if pools[c] and len(out) < k:
                out.append(pools[c].pop())
    return out


def _plot_worker(args: tuple) -> list[str]:
    from services.lab import plots

    path, rec, max_time, params, out_dir = args
    try:
        return plots.plot_trial(path, rec["start"], rec["seed"], out_dir, max_time=max_time, params=params,
                                record=rec)
    except Exception:  # a plot must not lose the experiment
        sys.stderr.write(f"plot of {rec['scenario']} start {rec['start']} seed {rec['seed']} failed:\n"
                         f"{traceback.format_exc(limit=4)}")
        return []


def run_experiment(paths: list[str], *, trials: int = 20, workers: int | None = None, seed: int = 0,
                   mode: str = "inproc", out: str = "experiment", max_time: float = 120.0,
                   resume: bool = False, overwrite: bool = False, plots: int = 4, params: dict | None = None,
                   trial_timeout: float | None = None, progress_stream: TextIO | None = None,
                   quiet: bool = False, cluster: str | None = None) -> dict:
    """Run (or finish) an experiment and write its files; returns the summary.
    ``cluster``: the trials run on that Dask scheduler's workers (the plots here)."""
    jobs = plan(paths, trials, seed)
    pool = None
    if cluster:  # connected before any file changes: a wrong address costs nothing
        from services.lab.cluster import ClusterPool

        pool = ClusterPool(cluster, what="qnav experiment")
    try:
        return _run_experiment(jobs, paths, pool, trials=trials, workers=workers, seed=seed, mode=mode, out=out,
                               max_time=max_time, resume=resume, overwrite=overwrite, plots=plots, params=params,
                               trial_timeout=trial_timeout, progress_stream=progress_stream, quiet=quiet,
                               cluster=cluster)
    finally:
        if pool is not None:
            pool.close()


def _run_experiment(jobs: list[Job], paths: list[str], pool, *, trials: int, workers: int | None, seed: int,
                    mode: str, out: str, max_time: float, resume: bool, overwrite: bool, plots: int,
                    params: dict | None, trial_timeout: float | None, progress_stream: TextIO | None, quiet: bool,
                    cluster: str | None) -> dict:
    os.makedirs(out, exist_ok=True)
    tpath = os.path.join(out, "trials.jsonl")
    existing = read_records(tpath)
    if existing and not resume:
        if not overwrite:
            raise QnavError(f"{tpath} already holds {len(existing)} trials: pass --resume to finish that "
                             f"experiment, --overwrite to start again, or another --out")
    if not resume and os.path.exists(tpath):
        os.remove(tpath)
        existing = []
    camera = ((params or {}).get("base") or {}).get("camera", "render")
    other = sorted({r.get("camera", "render") for r in existing} - {camera})
    if other:
        raise QnavError(f"cannot resume the experiment in {out} with --camera {camera}: its trials ran with "
                         f"--camera {', '.join(other)}; use the same camera, or another --out")
    wanted = {j.key for j in jobs}
    have = {record_key(r) for r in existing}
    todo = [j for j in jobs if j.key not in have]
    timeout = trial_timeout if trial_timeout is not None else 60.0 + 10.0 * max_time
    config = {"scenarios": [os.path.abspath(p) for p in paths], "scenario_names": sorted({j.scenario for j in jobs}),
              "trials": trials, "seed": seed, "mode": mode, "max_time": max_time,
              "workers": pool.workers if pool is not None else workers or os.cpu_count(),
              "params": params or {}, "out": os.path.abspath(out), "planned": len(jobs), "cluster": cluster}
    with open(os.path.join(out, "experiment.json"), "w") as f:
        json.dump(config, f, indent=2)
    prog = None
    if not quiet:
        prog = Progress(len(jobs), done=len(jobs) - len(todo), stream=progress_stream)
        prog.update()
    try:
        run_trials(todo, tpath, mode=mode, workers=workers, max_time=max_time, params=params, timeout=timeout,
                   progress=prog, cluster=pool)
    finally:
        if prog is not None:
            prog.close()
    records = [r for r in read_records(tpath) if record_key(r) in wanted]
    # one record per trial (a resumed run never repeats one, but be safe)
    uniq: dict[tuple, dict] = {}
    for r in records:
        uniq[record_key(r)] = r
    records = list(uniq.values())
    summary = summarise(records)
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=2)
    plot_files: list[str] = []
    if plots > 0 and records:
        pdir = os.path.join(out, "plots")
        os.makedirs(pdir, exist_ok=True)
        by_name = {j.scenario: j.path for j in jobs}
        chosen = sample_for_plots(records, plots, seed)
        args = [(by_name[r["scenario"]], r, max_time, params, pdir) for r in chosen]
        if not quiet:
            n_failed = sum(1 for r in chosen if not r.get("reached"))
            sys.stderr.write(f"plotting {len(args)} trials, {n_failed} failed ones first (re-run in-process) ...\n")
        w = max(1, min(workers or os.cpu_count() or 1, len(args)))
        pctx = mp.get_context("spawn")
        stop = pctx.Event()
        from rich.console import Console
        from rich.progress import BarColumn, MofNCompleteColumn, TimeElapsedColumn, TimeRemainingColumn
        from rich.progress import Progress as Bar

        console = Console(stderr=True)
        with _pool(pctx, w, stop) as pool, Bar("plotting", BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                                                 "ETA", TimeRemainingColumn(), console=console,
                                                 disable=quiet or not console.is_terminal) as bar:
            task = bar.add_task("plotting", total=len(args))
            for files in pool.imap(_plot_worker, args):
                plot_files.extend(files)
                bar.advance(task)
                if not quiet and not console.is_terminal:
                    sys.stderr.write(f"plotted {int(bar.tasks[0].completed)}/{len(args)}\n")
    with open(os.path.join(out, "table.md"), "w") as f:
        f.write(render_table(summary, config, plot_files, failures=[r for r in records if not r.get("reached")]))
    return summary


# ---------------------------------------------------------------- benchmark
BENCH_SCENARIO = "class4_walls.yaml"


def bench_sim(quick: bool = False) -> dict:
    """``qnav bench sim``: simulated seconds per wall second of one whole
    class-4 trial (class4_walls, start 0, seed 1, to its end: arrival or
    300 simulated seconds; 20 with ``quick``), in-process and over Zenoh in
    lockstep.  Wall time counts everything a single ``qnav run`` pays: the
    in-process figure includes importing the services and building the
    scene, the Zenoh one starting the router and the service processes.
    The ``model_`` figures are the same trial in the fast sensor mode
    (``--camera model``: no frames rendered or searched)."""
    from sim.scenario import SCENARIO_DIR
    from services.launch.trial import run_trial

    path = os.path.join(SCENARIO_DIR, BENCH_SCENARIO)
    max_time = 20.0 if quick else 300.0
    out: dict[str, Any] = {"scenario": "class4_walls", "start": 0, "seed": 1, "max_time_s": max_time}
    for camera, pre in (("render", ""), ("model", "model_")):
        for mode in ("inproc", "zenoh"):
            t0 = time.monotonic()
            rec = run_trial(path, start=0, seed=1, mode=mode, max_time=max_time, timeout=600.0, camera=camera)
            wall = time.monotonic() - t0
            out[f"{pre}{mode}_realtime_factor"] = round(rec["sim_time_s"] / wall, 2) if wall > 0 else None
            out[f"{pre}{mode}_sim_s"] = rec["sim_time_s"]
            out[f"{pre}{mode}_wall_s"] = round(wall, 3)
            out[f"{pre}{mode}_outcome"] = "reached" if rec["reached"] else rec["failure"]
            out[f"{pre}{mode}_sha256"] = rec["trajectory_sha256"]
        out[f"{pre}same_trajectory"] = out[f"{pre}inproc_sha256"] == out[f"{pre}zenoh_sha256"]
    out["cpu_count"] = os.cpu_count()
    return out
