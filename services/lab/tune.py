"""``qnav tune``: an evolutionary search (CMA-ES) over the agents' bidding parameters.

The paper's parameters came from an evolutionary search on a simulator
(section 7, after Ambastha et al. 2002).  ``qnav tune TRAIN... --budget N
--out DIR`` does the same with the ``cma`` package: every candidate is a set
of the parameters in :data:`SPACE`, scored by trials on the training
scenarios (``--trials K`` from every start of every scenario, with the same
trial seeds for every candidate, so candidates differ by their parameters and
not by their luck):

    score = success_rate - time_weight * mean normalised time

where a trial's normalised time is its simulated time over ``--max-time``
when it reached the target and 1 when it did not.  The default time weight,
0.5 / (trials per evaluation), is below the worth of one more success, so the
order is lexicographic: success rate first, then time.  The parameters'
defaults are evaluation 0 (the baseline); the budget counts it.  After the
search, the best candidate and the defaults are run on the ``--holdout``
scenarios, which the search never saw.

Everything lives in DIR, so an interrupted search loses at most the trials
in flight and ``--resume`` continues it (with the same or a larger budget):

* ``trials.jsonl``: every trial's record (as ``qnav experiment`` writes it)
  plus ``eval`` and ``params_sha``; a resumed evaluation reuses its trials;
* ``evals.jsonl``: one line per finished evaluation (its parameters, its
  normalised coordinates, its score and statistics);
* ``search.json``: where the optimiser is (generation, step size, mean);
  for people: a resume rebuilds the optimiser by replaying ``evals.jsonl``
  into a fresh one with the same seed (see :class:`Search`);
* ``tune.json``: the settings (a resume must keep those that change scores);
* ``best.yaml``: the best parameters, ``{service: {name: value}}``, the
  format ``qnav run``, ``qnav up`` and ``qnav experiment`` take as
  ``--params FILE``;
* ``report.json`` and ``report.md``: default against best, on the training
  and the hold-out scenarios.

Trials run in spawned worker processes through :mod:`services.lab.experiment`'s
worker (the same code path as ``qnav experiment``), in one pool kept for the
whole search so every core stays busy across candidates; with ``--cluster``,
on a Dask cluster's workers instead (:mod:`services.lab.cluster`; the same
records and scores).
"""
from __future__ import annotations

import hashlib
import json
import math
import multiprocessing as mp
import os
import statistics
import sys
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass
from typing import Any, Sequence, TextIO

from services.runtime.errors import QnavError

from services.lab import experiment as ex
from services.launch.config import merge_params
from services.launch.trial import camera_params

MARGIN = 0.01  # a bid kept "above" another stays at least this much above it
SIG_DIGITS = 4  # parameters are rounded to this many significant digits before they are evaluated


# ------------------------------------------------------------------- space
@dataclass(frozen=True)
class Dim:
    """One searched parameter: ``service``'s ``Params.name`` in [low, high].

    ``log``: searched on a log scale.  ``bid``: a highest bid, which the
    Communicator refuses above its cap for ``service``, so ``high`` must not
    exceed that cap.  ``above``: parameters (``service.name``) this one stays
    at least :data:`MARGIN` above (searched ones earlier in the table, or a
    fixed parameter's default)."""

    service: str
    name: str
    low: float
    high: float
    log: bool = False
    bid: bool = False
    above: tuple[str, ...] = ()
    doc: str = ""

    @property
    def key(self) -> str:
        return f"{self.service}.{self.name}"


# The search space, in one place.  Not searched, on purpose: the arbiters'
# caps (the Coordinator's and the Communicator's), the Pilot's obstacle
# avoidance bid (it must stay above every navigation cap and below teleop's
# 1.0) and its look-ahead bid's clip; the searched bids stay within the
# Communicator's caps (checked by :func:`check_space`), and omega stays above
# kappa1, kappa2 and gamma_r, as the paper wants of the Rescuer.
SPACE: tuple[Dim, ...] = (
    Dim("target_tracker", "kappa1", 0.3, 0.8, bid=True, doc="eq. (7): highest move bid"),
    Dim("target_tracker", "kappa2", 0.2, 0.8, bid=True, doc="eq. (8): highest look bid"),
    Dim("target_tracker", "alpha", 0.5, 8.0, log=True, doc="eq. (7): how fast move bids fall with imprecision"),
    Dim("target_tracker", "beta", 0.25, 4.0, log=True, doc="eq. (6): shape of the imprecision function"),
    Dim("target_tracker", "phi", 0.2, 0.9, doc="alpha-cut level of the at-target test"),
    Dim("target_tracker", "delta", 0.4, 2.0, doc="at target within delta robot sizes of the box"),
    Dim("risk_manager", "gamma_a", 0.25, 4.0, log=True, doc="eq. (9): weight shape of landmarks ahead"),
    Dim("risk_manager", "gamma_b", 0.25, 4.0, log=True, doc="eq. (9): weight shape of landmarks around"),
    Dim("risk_manager", "gamma_r", 0.2, 0.8, bid=True, doc="eqs. (10)-(11): highest look bid"),
    Dim("rescuer", "omega", 0.5, 0.9, bid=True,
        above=("target_tracker.kappa1", "target_tracker.kappa2", "risk_manager.gamma_r"),
        doc="the Rescuer's constant bid, above every other navigation agent's"),
    Dim("rescuer", "imprecision_threshold", 0.3, 0.9, above=("rescuer.imprecision_ok",),
        doc="I-bar: stop and scan above this imprecision"),
    Dim("pilot", "max_dist_not_looking", 0.3, 3.0, log=True, doc="eq. (5): metres before looking ahead is urgent"),
    Dim("pilot", "exp", 0.5, 4.0, log=True, doc="eq. (5): exponent"),
)


def _params_class(service: str):
    from services.launch import registry

    return registry.load(service).Params


def defaults(space: Sequence[Dim] = SPACE) -> dict[str, dict[str, float]]:
    """The searched parameters' defaults, ``{service: {name: value}}``."""
    out: dict[str, dict[str, float]] = {}
    for d in space:
        field = _params_class(d.service).model_fields[d.name]
        out.setdefault(d.service, {})[d.name] = float(field.get_default(call_default_factory=True))
    return out


def _fixed(key: str) -> float:
    service, _, name = key.partition(".")
    return float(_params_class(service).model_fields[name].get_default(call_default_factory=True))


def check_space(space: Sequence[Dim] = SPACE) -> None:
    """Raise ``ValueError`` unless every entry names a float parameter of its
    service's ``Params``, its bounds are inside the parameter's own, its
    default is inside them, a bid's high is within the Communicator's cap and
    every ``above`` can be kept."""
    from annotated_types import Ge, Gt, Le, Lt

    from services.communicator import CommunicatorParams

    caps = CommunicatorParams().caps
    keys = [d.key for d in space]
    if len(set(keys)) != len(keys):
        raise ValueError("the search space names a parameter twice")
    highs: dict[str, float] = {}
    for d in space:
        P = _params_class(d.service)
        if d.name not in P.model_fields:
            raise ValueError(f"search space: {d.service} has no parameter {d.name!r} "
                             f"(known: {', '.join(sorted(P.model_fields))})")
        field = P.model_fields[d.name]
        if field.annotation not in (float, int):
            raise ValueError(f"search space: {d.key} is a {field.annotation}, not a number")
        if not d.low < d.high or (d.log and d.low <= 0):
            raise ValueError(f"search space: {d.key} has bounds [{d.low}, {d.high}]")
        for m in field.metadata:
            if (isinstance(m, Ge) and d.low < m.ge) or (isinstance(m, Gt) and d.low <= m.gt) \
                    or (isinstance(m, Le) and d.high > m.le) or (isinstance(m, Lt) and d.high >= m.lt):
                raise ValueError(f"search space: {d.key} bounds [{d.low}, {d.high}] leave the parameter's own ({m})")
        if d.bid:
            cap = caps.get(d.service)
            if cap is None or d.high > cap + 1e-12:
                raise ValueError(f"search space: {d.key} may bid up to {d.high}, above the Communicator's cap "
                                 f"{cap} for {d.service}")
        floor = d.low
        for a in d.above:
            if a in highs:
                floor = max(floor, highs[a] + MARGIN)
            elif a in keys:
                raise ValueError(f"search space: {d.key} must come after {a}, which it stays above")
            else:
                floor = max(floor, _fixed(a) + MARGIN)
        if floor > d.high + 1e-12:
            raise ValueError(f"search space: {d.key} cannot stay above {', '.join(d.above)} within {d.high}")
        default = float(field.get_default(call_default_factory=True))
        if not d.low <= default <= d.high:
            raise ValueError(f"search space: the default {default} of {d.key} is outside [{d.low}, {d.high}]")
        highs[d.key] = d.high


def _round(v: float) -> float:
    return float(f"{v:.{SIG_DIGITS}g}")


def _floor(d: Dim, values: dict[str, float]) -> float:
    lo = d.low
    for a in d.above:
        lo = max(lo, (values[a] if a in values else _fixed(a)) + MARGIN)
    return min(lo, d.high)


def decode(x: Sequence[float], space: Sequence[Dim] = SPACE) -> dict[str, dict[str, float]]:
    """Normalised coordinates (each in [0, 1]) to parameters ``{service: {name: value}}``."""
    if len(x) != len(space):
        raise ValueError(f"{len(x)} coordinates for a {len(space)}-parameter space")
    values: dict[str, float] = {}
    out: dict[str, dict[str, float]] = {}
    for d, u in zip(space, x):
        u = min(1.0, max(0.0, float(u)))
        lo = _floor(d, values)
        if d.log:
            v = math.exp(math.log(lo) + u * (math.log(d.high) - math.log(lo)))
        else:
            v = lo + u * (d.high - lo)
        v = min(d.high, max(lo, _round(v)))
        values[d.key] = v
        out.setdefault(d.service, {})[d.name] = v
    return out


def encode(params: dict[str, dict[str, float]], space: Sequence[Dim] = SPACE) -> list[float]:
    """The inverse of :func:`decode` (clipped to [0, 1])."""
    values: dict[str, float] = {}
    x = []
    for d in space:
        v = float(params[d.service][d.name])
        lo = _floor(d, values)
        if d.high <= lo:
            u = 0.0
        elif d.log:
            u = (math.log(v) - math.log(lo)) / (math.log(d.high) - math.log(lo))
        else:
            u = (v - lo) / (d.high - lo)
        values[d.key] = v
        x.append(min(1.0, max(0.0, u)))
    return x


def validate(params: dict[str, dict[str, Any]]) -> None:
    """Build every service's ``Params`` from ``params`` (raises when one refuses a value)."""
    for service, vals in params.items():
        _params_class(service)(**vals)


def space_table(space: Sequence[Dim] = SPACE) -> list[dict]:
    dflt = defaults(space)
    return [dict(asdict(d), above=list(d.above), default=dflt[d.service][d.name]) for d in space]


def params_sha(params: dict) -> str:
    return hashlib.sha256(json.dumps(params, sort_keys=True).encode()).hexdigest()[:16]


# ------------------------------------------------------------------- score
def evaluate_records(records: list[dict], max_time: float, time_weight: float) -> dict:
    """An evaluation's score and statistics from its trial records."""
    n = len(records)
    ok = [r for r in records if r.get("reached")]
    norm = [min(1.0, float(r["sim_time_s"]) / max_time) if r.get("reached") else 1.0 for r in records]
    succ = len(ok) / n if n else 0.0
    mean_t = statistics.fmean(norm) if norm else 1.0
    per: dict[str, list[dict]] = {}
    for r in records:
        per.setdefault(r["scenario"], []).append(r)
    failures: dict[str, int] = {}
    for r in records:
        if not r.get("reached"):
            failures[r.get("failure") or "unknown"] = failures.get(r.get("failure") or "unknown", 0) + 1

    def med(rs: list[dict]) -> float | None:
        xs = [float(r["sim_time_s"]) for r in rs]
        return round(statistics.median(xs), 3) if xs else None

    return {
        "score": round(succ - time_weight * mean_t, 6),
        "success_rate": round(succ, 4),
        "successes": len(ok),
        "trials": n,
        "mean_norm_time": round(mean_t, 4),
        "median_sim_time_s": med(records),
        "median_sim_time_s_reached": med(ok),
        "failures": dict(sorted(failures.items())),
        "scenarios": {k: {"trials": len(v), "success_rate": round(sum(bool(r.get("reached")) for r in v) / len(v), 4),
                          "median_sim_time_s": med(v)} for k, v in sorted(per.items())},
        "wall_s": round(sum(float(r.get("wall_time_s") or 0.0) for r in records), 3),
    }


# --------------------------------------------------------------- files
read_jsonl = ex.read_jsonl


def _append(path: str, obj: dict) -> None:
    with open(path, "a") as f:
        f.write(json.dumps(obj) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _write_atomic(path: str, data: bytes) -> None:
    tmp = path + ".tmp"
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def write_params(path: str, params: dict, header: str = "") -> None:
    """A parameters file ``{service: {name: value}}`` (YAML), with comment lines first."""
    import yaml

    text = "".join(f"# {line}\n" for line in header.splitlines()) + yaml.safe_dump(params, sort_keys=True)
    _write_atomic(path, text.encode())


# --------------------------------------------------------------- running
def _tagged(args: tuple) -> tuple[Any, dict]:
    tag, job_args = args
    return tag, ex._worker(job_args)


class TuneProgress(ex.Progress):
    """``qnav experiment``'s progress bar, with the best score so far."""

    best: float | None = None

    def line(self) -> str:
        return super().line() + ("" if self.best is None else f"  best score {self.best:.3f}")


@dataclass
class Candidate:
    eval: Any            # an int for a training evaluation; "holdout:<eval>" for a hold-out one
    phase: str           # "train" or "holdout"
    params: dict
    jobs: list
    generation: int | None = None
    x: list[float] | None = None


def _lost(args: tuple, exc: BaseException) -> tuple[Any, dict]:
    """The tagged record of a trial whose cluster workers all died under it."""
    tag, job_args = args
    return tag, ex.lost_record(job_args, exc)


class Evaluator:
    """Runs candidates' trials in one pool of spawned workers (created when
    first needed), or on a Dask cluster (``cluster``: a
    :class:`~services.lab.cluster.ClusterPool`), reusing trials already in
    trials.jsonl, and appends each finished evaluation to evals.jsonl."""

    def __init__(self, out: str, *, mode: str, workers: int | None, max_time: float, timeout: float,
                 time_weight: float, progress: TuneProgress | None, cluster=None, camera: str = "render") -> None:
        self.out, self.mode, self.max_time, self.timeout = out, mode, max_time, timeout
        self.camera = camera
        self.workers = max(1, workers or os.cpu_count() or 1)
        self.time_weight, self.progress = time_weight, progress
        self.trials_path = os.path.join(out, "trials.jsonl")
        self.evals_path = os.path.join(out, "evals.jsonl")
        self.have: dict[tuple, dict] = {}
        for r in read_jsonl(self.trials_path):
            if "params_sha" in r and {"scenario", "start", "seed"} <= r.keys():
                self.have[(r["params_sha"],) + ex.record_key(r)] = r
        self.pool = None
        self.stop = None
        self.cluster = cluster

    def _pool(self):
        if self.pool is None and self.cluster is not None:
            self.pool = self.cluster
        if self.pool is None:
            ctx = mp.get_context("spawn")
            self.stop = ctx.Event()
            self.pool = ctx.Pool(self.workers, initializer=ex._worker_init, initargs=(self.stop,))
        return self.pool

    def close(self, abort: bool = False) -> None:
        if self.pool is None:
            return
        if abort:
            if self.stop is not None:
                self.stop.set()  # workers leave after their trial; Zenoh trials stop their processes first
            self.pool.terminate()
        else:
            self.pool.close()
        self.pool.join()
        self.pool = None

    def evaluate(self, cands: list[Candidate]) -> list[dict]:
        """Evaluate ``cands`` (their missing trials in parallel); returns their evals.jsonl lines, in order."""
        shas = [params_sha(c.params) for c in cands]
        todo = []
        for i, (c, sha) in enumerate(zip(cands, shas)):
            for j in c.jobs:
                if (sha,) + j.key not in self.have:
                    p = c.params if self.camera == "render" else merge_params(c.params, camera_params(self.camera))
                    todo.append(((i, sha), (j, self.mode, self.max_time, p, self.timeout)))
        missing = [sum(1 for (i, _), _ in todo if i == k) for k in range(len(cands))]
        results: dict[int, dict] = {}

        def finish(k: int) -> None:
            c, sha = cands[k], shas[k]
            recs = [self.have[(sha,) + j.key] for j in c.jobs]
            if recs and all(r.get("failure") == "error" for r in recs):
                raise QnavError(f"every trial of evaluation {c.eval} raised an exception; the first:\n"
                                 f"{recs[0].get('error')}")
            line = {"eval": c.eval, "phase": c.phase, "generation": c.generation, "x": c.x, "params": c.params,
                    "params_sha": sha, **evaluate_records(recs, self.max_time, self.time_weight),
                    "finished": time.strftime("%Y-%m-%dT%H:%M:%S")}
            _append(self.evals_path, line)
            results[k] = line
            if self.progress is not None and c.phase == "train":
                self.progress.best = line["score"] if self.progress.best is None else max(self.progress.best,
                                                                                           line["score"])

        for k in range(len(cands)):
            if missing[k] == 0:
                finish(k)
        if todo:
            try:
                pool = self._pool()
                done = (pool.imap_unordered(_tagged, todo, lost=_lost) if self.cluster is not None
                        else pool.imap_unordered(_tagged, todo))
                for (k, sha), rec in done:
                    rec["eval"] = cands[k].eval
                    rec["params_sha"] = sha
                    _append(self.trials_path, rec)
                    self.have[(sha,) + ex.record_key(rec)] = rec
                    missing[k] -= 1
                    if missing[k] == 0:
                        finish(k)
                    if self.progress is not None:
                        self.progress.update(rec)
            except BaseException:
                self.close(abort=True)
                raise
        return [results[k] for k in range(len(cands))]


# ------------------------------------------------------------------ CMA-ES
def _cma_seed(seed: int) -> int:
    return 1 + seed % (2 ** 31 - 2)  # cma takes 0 for "from the clock"


class Search:
    """The CMA-ES state: the optimiser, its generation, the points it asked
    for and the evaluation number of the first (evaluations are numbered in
    the order they are asked for; a generation may ask for more points than
    the population, when cma injects some).

    It is rebuilt from evals.jsonl rather than unpickled: a fresh optimiser
    with the same seed asks the same points and is told the recorded scores,
    generation by generation (:meth:`replay`; milliseconds).  An optimiser
    unpickled in another process is not the same: cma keys its archive of
    injected points by Python's hash, which differs between processes, so the
    resumed search would drift from the uninterrupted one.  NumPy's global
    random state, which cma draws from, is swapped for the search's own
    around every ask and tell, so nothing else in the process moves it."""

    def __init__(self, es, rng_state, generation: int = 0, asked: list[list[float]] | None = None,
                 first: int = 1) -> None:
        self.es, self.rng_state = es, rng_state
        self.generation, self.asked, self.first = generation, asked or [], first

    @contextmanager
    def _rng(self):
        import numpy as np

        outside = np.random.get_state()
        np.random.set_state(self.rng_state)
        try:
            yield
        finally:
            self.rng_state = np.random.get_state()
            np.random.set_state(outside)

    def ids(self) -> list[int]:
        return list(range(self.first, self.first + len(self.asked)))

    def ask(self) -> None:
        import warnings

        with self._rng(), warnings.catch_warnings():  # cma warns when it injects a point; the log need not
            warnings.simplefilter("ignore", UserWarning)
            self.asked = [[float(v) for v in x] for x in self.es.ask()]

    def tell(self, scores: list[float]) -> None:
        import numpy as np

        with self._rng():
            self.es.tell([np.asarray(x) for x in self.asked], [-s for s in scores])  # cma minimises
        self.generation += 1
        self.first += len(self.asked)
        self.ask()

    def stop(self) -> dict:
        """cma's termination conditions met, but for the iteration and evaluation limits (the budget is ours)."""
        st = self.es.stop()
        return {str(k): str(v) for k, v in st.items() if k not in ("maxiter", "maxfevals")}

    def summary(self) -> dict:
        return {"generation": self.generation, "next_eval": self.first, "sigma": float(self.es.sigma),
                "mean": [float(v) for v in self.es.mean], "mean_params": decode(list(self.es.mean))}

    @classmethod
    def fresh(cls, x0: list[float], sigma0: float, popsize: int | None, seed: int) -> Search:
        import cma
        import numpy as np

        outside = np.random.get_state()
        try:
            opts = {"bounds": [0.0, 1.0], "seed": _cma_seed(seed), "verbose": -9, "verb_log": 0, "verb_disp": 0}
            if popsize:
                opts["popsize"] = popsize
            es = cma.CMAEvolutionStrategy(x0, sigma0, opts)  # seeds NumPy's global random state
            s = cls(es, np.random.get_state())
        finally:
            np.random.set_state(outside)
        s.ask()
        return s

    @classmethod
    def replay(cls, x0: list[float], sigma0: float, popsize: int | None, seed: int,
               done: dict[int, dict]) -> Search:
        """The search after the finished evaluations ``done`` (eval -> its evals.jsonl line)."""
        s = cls.fresh(x0, sigma0, popsize, seed)
        while True:
            for i, x in zip(s.ids(), s.asked):
                if i in done and (done[i].get("x") is None
                                  or max(abs(a - b) for a, b in zip(done[i]["x"], x)) > 1e-12):
                    raise QnavError(f"cannot rebuild the search: evaluation {i} in evals.jsonl is not the point "
                                     f"the optimiser asks for (another cma version, or other settings?); start "
                                     f"again with --overwrite or another --out")
            if not all(i in done for i in s.ids()):
                return s
            s.tell([done[i]["score"] for i in s.ids()])


# ------------------------------------------------------------------ the run
SCORE_KEYS = ("train", "trials", "seed", "mode", "max_time", "popsize", "sigma0", "time_weight", "space", "camera")


def run_tune(train: list[str], *, budget: int, out: str, holdout: Sequence[str] = (), trials: int = 1,
             workers: int | None = None, seed: int = 0, mode: str = "inproc", max_time: float = 120.0,
             popsize: int | None = None, sigma0: float = 0.25, time_weight: float | None = None,
             trial_timeout: float | None = None, resume: bool = False, overwrite: bool = False,
             quiet: bool = False, progress_stream: TextIO | None = None, recheck: int = 0,
             recheck_trials: int = 2, cluster: str | None = None, camera: str = "render") -> dict:
    """Run (or continue) a search and write its files; returns the report.

    ``camera``: ``model`` runs every trial in the fast sensor mode
    (``sim/sensor_model.py``), ``render`` (the default) with rendered frames.

    ``cluster``: the trials run on that Dask scheduler's workers
    (:mod:`services.lab.cluster`); the records and scores are the same.

    ``recheck`` > 0: after the search, the ``recheck`` best training
    evaluations and the defaults run ``recheck_trials`` more trials from
    every training start, with trial seeds the search never used, and the
    best is the one whose score over all its training trials (the search's
    and the recheck's) is highest.  With one or two trials per start a
    search's best is often its luckiest candidate, not its best one."""
    check_space()
    if budget < 1:
        raise QnavError("--budget must be at least 1 (evaluation 0 is the defaults)")
    if trials < 1:
        raise QnavError("--trials must be at least 1")
    if recheck < 0 or (recheck and recheck_trials < 1):
        raise QnavError("--recheck must be at least 0 and --recheck-trials at least 1")
    train_jobs = ex.plan(train, trials, seed)
    # the recheck's trials: the next trial indices of the same plan (seeds the search never used)
    recheck_jobs = [j for j in ex.plan(train, trials + recheck_trials, seed) if j.trial >= trials] if recheck else []
    hold_jobs = ex.plan(holdout, trials, seed) if holdout else []
    train_names = sorted({j.scenario for j in train_jobs})
    hold_names = sorted({j.scenario for j in hold_jobs})
    both = set(train_names) & set(hold_names)
    if both:
        raise QnavError(f"hold-out scenarios must not be trained on: {', '.join(sorted(both))}")
    n = len(train_jobs)
    w = time_weight if time_weight is not None else 0.5 / n
    config = {"train": train_names, "train_paths": [os.path.abspath(p) for p in train],
              "holdout": hold_names, "holdout_paths": [os.path.abspath(p) for p in holdout],
              "trials": trials, "seed": seed, "mode": mode, "max_time": max_time, "popsize": popsize,
              "sigma0": sigma0, "time_weight": w, "space": space_table(), "budget": budget,
              "trials_per_evaluation": n, "workers": workers or os.cpu_count(), "recheck": recheck,
              "recheck_trials": recheck_trials if recheck else 0, "cluster": cluster, "camera": camera}
    camera_params(camera)  # refuses a camera that is neither

    pool = None
    if cluster:  # connected before any file changes: a wrong address costs nothing
        from services.lab.cluster import ClusterPool

        pool = ClusterPool(cluster, what="qnav tune")
        config["workers"] = pool.workers  # the cluster's worker processes when it connected
    try:
        return _run_tune(config, pool, train=train, budget=budget, out=out, trials=trials, seed=seed,
                         max_time=max_time, popsize=popsize, sigma0=sigma0, time_weight=time_weight,
                         trial_timeout=trial_timeout, resume=resume, overwrite=overwrite, quiet=quiet,
                         progress_stream=progress_stream, recheck=recheck, recheck_trials=recheck_trials, w=w,
                         n=n, train_jobs=train_jobs, recheck_jobs=recheck_jobs, hold_jobs=hold_jobs,
                         train_names=train_names, mode=mode, workers=workers)
    finally:
        if pool is not None:
            pool.close()


def _run_tune(config: dict, pool, *, train, budget, out, trials, seed, max_time, popsize, sigma0, time_weight,
              trial_timeout, resume, overwrite, quiet, progress_stream, recheck, recheck_trials, w, n, train_jobs,
              recheck_jobs, hold_jobs, train_names, mode, workers) -> dict:
    os.makedirs(out, exist_ok=True)
    paths = {k: os.path.join(out, f) for k, f in (("evals", "evals.jsonl"), ("trials", "trials.jsonl"),
                                                   ("search", "search.json"), ("config", "tune.json"))}
    existing = read_jsonl(paths["evals"])
    if existing and not resume and not overwrite:
        raise QnavError(f"{paths['evals']} already holds {len(existing)} evaluations: pass --resume to continue "
                         f"that search, --overwrite to start again, or another --out")
    if not resume:
        for k in ("evals", "trials", "search"):
            if os.path.exists(paths[k]):
                os.remove(paths[k])
        existing = []
    elif os.path.exists(paths["config"]):
        with open(paths["config"]) as f:
            old = json.load(f)
        diff = [k for k in SCORE_KEYS
                if old.get(k, "render" if k == "camera" else None) != json.loads(json.dumps(config[k]))]
        if diff:
            why = " (the search space or a searched parameter's default changed)" if "space" in diff else ""
            raise QnavError(f"cannot resume the search in {out}: {', '.join(diff)} differ from its tune.json"
                             f"{why}; they change the scores: use the same settings, or another --out")
    with open(paths["config"], "w") as f:
        json.dump(config, f, indent=2)

    done: dict[int, dict] = {e["eval"]: e for e in existing if e.get("phase") == "train"}
    held: dict[str, dict] = {e["params_sha"]: e for e in existing if e.get("phase") == "holdout"}
    dflt = defaults()
    validate(dflt)
    x0 = [min(0.95, max(0.05, u)) for u in encode(dflt)]  # CMA-ES starts inside the box, near the defaults

    total = budget * n + (2 * len(hold_jobs) if budget > 1 else len(hold_jobs)) + (recheck + 1) * len(recheck_jobs)
    prog = None
    if not quiet:
        prog = TuneProgress(total, done=min(total, sum(e["trials"] for e in existing)), stream=progress_stream)
        prog.best = max((e["score"] for e in done.values()), default=None)
        prog.update()
    timeout = trial_timeout if trial_timeout is not None else 60.0 + 10.0 * max_time
    ev = Evaluator(out, mode=mode, workers=workers, max_time=max_time, timeout=timeout, time_weight=w, progress=prog,
                   cluster=pool, camera=config.get("camera", "render"))
    stopped: dict = {}

    def note(search: Search) -> None:
        with open(paths["search"], "w") as f:
            json.dump(search.summary(), f, indent=2)

    try:
        search = None
        if budget > 1 or any(i >= 1 for i in done):
            search = Search.replay(x0, sigma0, popsize, seed, done)
            note(search)
        while True:
            stopped = search.stop() if search is not None and search.generation > 0 else {}
            cands: list[Candidate] = []
            if 0 not in done:
                cands.append(Candidate(0, "train", dflt, train_jobs))
            if search is not None and not stopped:
                for i, x in zip(search.ids(), search.asked):
                    if i not in done and i < budget:
                        p = decode(x)
                        validate(p)
                        cands.append(Candidate(i, "train", p, train_jobs, search.generation, x))
            for line in ev.evaluate(cands):
                done[line["eval"]] = line
            if search is None or stopped or not all(i in done for i in search.ids()):
                break
            search.tell([done[i]["score"] for i in search.ids()])
            note(search)
            if min(search.ids()) >= budget:
                break
        train_done = {i: e for i, e in done.items() if i < budget} or done
        best_id = max(sorted(train_done), key=lambda i: train_done[i]["score"])  # ties: the earlier one
        recheck_rows: list[dict] = []
        if recheck_jobs:
            best_id, recheck_rows = _recheck(ev, train_done, recheck, train_jobs, recheck_jobs, time_weight, prog)
        best = train_done[best_id]
        hold: dict[int, dict] = {}
        if hold_jobs:
            want = [(0, dflt)] + ([(best_id, best["params"])] if best_id != 0 else [])
            need = [Candidate(f"holdout:{i}", "holdout", p, hold_jobs) for i, p in want
                    if params_sha(p) not in held]
            if prog is not None:
                prog.total = prog.done + len(need) * len(hold_jobs)
            for line in ev.evaluate(need):
                held[line["params_sha"]] = line
            hold = {i: held[params_sha(p)] for i, p in want}
            hold.setdefault(best_id, hold[0])
        ev.close()
    except BaseException:
        ev.close(abort=True)
        raise
    finally:
        if prog is not None:
            prog.close()

    report = make_report(config, done, best_id, hold, stopped, budget, recheck_rows)
    rc = "" if not recheck_rows else (f", chosen among the {recheck} best and the defaults rechecked with "
                                      f"{recheck_trials} more trial(s) per start")
    header = (f"qnav tune: the best of {report['evaluations']} evaluations (eval {best_id}, score "
              f"{best['score']:.4f}; the defaults scored {done[0]['score']:.4f}){rc}\n"
              f"trained on {', '.join(train_names)}, {trials} trial(s) per start, max time {max_time:g} s\n"
              f"use with: qnav experiment SCENARIO... --params best.yaml")
    write_params(os.path.join(out, "best.yaml"), best["params"], header)
    with open(os.path.join(out, "report.json"), "w") as f:
        json.dump(report, f, indent=2)
    with open(os.path.join(out, "report.md"), "w") as f:
        f.write(render_report(report))
    return report


def _recheck(ev: Evaluator, train_done: dict[int, dict], k: int, train_jobs: list, recheck_jobs: list,
             time_weight: float | None, prog) -> tuple[int, list[dict]]:
    """Run the ``k`` best training evaluations (distinct parameters) and the
    defaults on ``recheck_jobs``; return the eval with the best score over
    all its training trials, and one row per candidate for the report."""
    order = sorted(sorted(train_done), key=lambda i: -train_done[i]["score"])  # ties: the earlier one
    top: list[int] = []
    seen: set[str] = set()
    for i in order:
        if len(top) == k:
            break
        sha = train_done[i]["params_sha"]
        if sha not in seen:
            top.append(i)
            seen.add(sha)
    if 0 not in top:
        top.append(0)
    # a candidate whose recheck trials are all recorded (a resumed run) is not run again
    need = [Candidate(f"recheck:{i}", "recheck", train_done[i]["params"], recheck_jobs) for i in top
            if any((train_done[i]["params_sha"],) + j.key not in ev.have for j in recheck_jobs)]
    if prog is not None:
        prog.total = prog.done + len(need) * len(recheck_jobs)
    ev.evaluate(need)
    rows = []
    for i in top:
        sha = train_done[i]["params_sha"]
        again = [ev.have[(sha,) + j.key] for j in recheck_jobs]
        recs = [ev.have[(sha,) + j.key] for j in train_jobs] + again
        w = time_weight if time_weight is not None else 0.5 / len(recs)
        rows.append({"eval": i, "search": _brief(train_done[i]),
                     "recheck": _brief(evaluate_records(again, ev.max_time, ev.time_weight)),
                     "all": evaluate_records(recs, ev.max_time, w)})
    best = max(rows, key=lambda r: (r["all"]["score"], -top.index(r["eval"])))
    return best["eval"], rows


def _brief(e: dict | None) -> dict | None:
    if e is None:
        return None
    keys = ("score", "success_rate", "successes", "trials", "mean_norm_time", "median_sim_time_s",
            "median_sim_time_s_reached", "failures", "scenarios")
    return {k: e[k] for k in keys if k in e}


def make_report(config: dict, done: dict[int, dict], best_id: int, hold: dict[int, dict], stopped: dict,
                budget: int, recheck_rows: list[dict] | None = None) -> dict:
    best = done[best_id]
    d = done[0]
    changed = {}
    for dim in SPACE:
        a, b = d["params"][dim.service][dim.name], best["params"][dim.service][dim.name]
        changed[dim.key] = {"default": a, "best": b, "low": dim.low, "high": dim.high}
    return {
        "train": config["train"], "holdout": config["holdout"], "budget": budget,
        "evaluations": sum(1 for i in done if i < budget), "trials_per_start": config["trials"],
        "trials_per_evaluation": config["trials_per_evaluation"], "max_time": config["max_time"],
        "seed": config["seed"],
        "score": {"formula": "success_rate - time_weight * mean(sim_time_s / max_time if reached else 1)",
                  "time_weight": config["time_weight"]},
        "default": {"eval": 0, "params": d["params"], "train": _brief(d), "holdout": _brief(hold.get(0))},
        "best": {"eval": best_id, "generation": best.get("generation"), "params": best["params"],
                 "train": _brief(best), "holdout": _brief(hold.get(best_id))},
        "parameters": changed,
        "cma_stop": stopped or None,
        "recheck": {"trials_per_start": config.get("recheck_trials"), "candidates": recheck_rows}
        if recheck_rows else None,
    }


def _cell(e: dict | None, k: str, pct: bool = False) -> str:
    if not e or e.get(k) is None:
        return "-"
    return f"{100 * e[k]:.0f}" if pct else f"{e[k]:.4g}"


def render_report(r: dict) -> str:
    lines = ["# qnav tune", "",
             f"CMA-ES over {len(r['parameters'])} bidding parameters: {r['evaluations']} evaluations (budget "
             f"{r['budget']}) of {r['trials_per_evaluation']} trials each ({r['trials_per_start']} per start) on "
             f"{', '.join(r['train'])}; max time {r['max_time']:g} s; seed {r['seed']}.",
             f"Score: {r['score']['formula']}, time_weight {r['score']['time_weight']:.4g} "
             "(below one trial's worth of success: success first, then time).",
             f"Hold-out scenarios (not trained on): {', '.join(r['holdout']) or 'none'}.", "",
             "| parameters | set | score | success (%) | median sim time (s) | failures |",
             "|---|---|---|---|---|---|"]
    for who in ("default", "best"):
        e = r[who]
        label = "defaults (eval 0)" if who == "default" else f"best (eval {e['eval']})"
        for phase in ("train", "holdout"):
            s = e[phase]
            if s is None:
                continue
            fails = ", ".join(f"{k} {v}" for k, v in (s.get("failures") or {}).items()) or "-"
            lines.append(f"| {label} | {phase} | {_cell(s, 'score')} | {_cell(s, 'success_rate', True)} | "
                         f"{_cell(s, 'median_sim_time_s')} | {fails} |")
    rc = r.get("recheck")
    if rc:
        lines += ["", f"Recheck: the best of the search and the defaults ran {rc['trials_per_start']} more "
                  "trial(s) from every training start, with new seeds; the best is the highest score over all "
                  "its training trials.", "",
                  "| eval | search score | recheck score | recheck success (%) | all: score | all: success (%) | "
                  "all: median sim time (s) |", "|---|---|---|---|---|---|---|"]
        for row in rc["candidates"]:
            mark = " (chosen)" if row["eval"] == r["best"]["eval"] else (" (defaults)" if row["eval"] == 0 else "")
            lines.append(f"| {row['eval']}{mark} | {_cell(row['search'], 'score')} | {_cell(row['recheck'], 'score')} | "
                         f"{_cell(row['recheck'], 'success_rate', True)} | {_cell(row['all'], 'score')} | "
                         f"{_cell(row['all'], 'success_rate', True)} | {_cell(row['all'], 'median_sim_time_s')} |")
    lines += ["", "The training figures of the best are the search's own (chosen for them, so optimistic); "
              "the hold-out figures are an unbiased check.", "",
              "| parameter | default | best | range |", "|---|---|---|---|"]
    for k, v in r["parameters"].items():
        lines.append(f"| {k} | {v['default']:g} | {v['best']:g} | [{v['low']:g}, {v['high']:g}] |")
    if r.get("cma_stop"):
        lines += ["", f"CMA-ES stopped early: {', '.join(r['cma_stop'])}."]
    return "\n".join(lines) + "\n"


# ---------------------------------------------------------------------- CLI
