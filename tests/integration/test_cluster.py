"""qnav experiment and qnav tune on a Dask cluster of local worker processes
(``qnav cluster scheduler`` and ``qnav cluster worker``): the same trial
records as a local run but for the wall time, a worker killed mid-trial has
its trial rerun on another, Ctrl-C cancels and ``--resume`` finishes, and a
wrong scheduler address is one line and a non-zero exit."""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess

import pytest
import yaml

pytest.importorskip("distributed")

from services.lab import experiment as ex  # noqa: E402
from services.lab import tune  # noqa: E402
from services.launch.supervisor import qnav_cmd  # noqa: E402
from sim.scenario import SCENARIO_DIR  # noqa: E402
from tests.support.paths import ROOT  # noqa: E402
from tests.support.wait import wait_until  # noqa: E402
from tests.support.records import canonical_records  # noqa: E402

TRIALS, MAX_TIME = 4, "6"  # four short class-1 trials from one start: the machinery, not the navigation


def _start(args: list[str], log) -> subprocess.Popen:
    return subprocess.Popen(qnav_cmd(*args), stdout=log, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                            start_new_session=True)


def _end(p: subprocess.Popen) -> None:
    if p.poll() is None:
        os.killpg(p.pid, signal.SIGTERM)
        try:
            p.wait(timeout=30)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()




@pytest.fixture(scope="module")
def scn(tmp_path_factory):
    with open(os.path.join(SCENARIO_DIR, "class1_single.yaml")) as f:
        data = yaml.safe_load(f)
    data["name"] = "one_start"
    data["starts"] = data["starts"][:1]
    p = tmp_path_factory.mktemp("scn") / "one_start.yaml"
    p.write_text(yaml.safe_dump(data))
    return str(p)


@pytest.fixture(scope="module")
def cluster(tmp_path_factory):
    """A scheduler and one worker process (others join in the tests); yields (address, a Client)."""
    from distributed import Client

    d = tmp_path_factory.mktemp("cluster")
    log = open(d / "scheduler.log", "w")
    procs = [_start(["cluster", "scheduler", "--host", "127.0.0.1", "--port", "0", "--http-port", "0"], log)]
    try:
        m = wait_until(lambda: re.search(r"scheduler at (tcp://\S+):", (d / "scheduler.log").read_text()), 60,
                       "the scheduler printing its address")
        addr = m.group(1)
        procs.append(_start(["cluster", "worker", addr, "--nworkers", "1", "--host", "127.0.0.1", "--name", "steady"],
                            open(d / "worker.log", "w")))
        client = Client(addr, timeout=30, set_as_default=False)
        wait_until(lambda: len(client.scheduler_info()["workers"]) == 1, 90, "the first worker joining")
        yield addr, client
        client.close()
    finally:
        for p in reversed(procs):
            _end(p)


@pytest.fixture(scope="module")
def local(scn, tmp_path_factory):
    """The reference: the same experiment in the local pool."""
    out = tmp_path_factory.mktemp("local") / "exp"
    ex.run_experiment([scn], trials=TRIALS, workers=1, max_time=float(MAX_TIME), out=str(out), plots=0, quiet=True)
    return out / "trials.jsonl"


def _experiment(scn, out, addr, *more, trials: int = TRIALS) -> list[str]:
    return ["experiment", scn, "--trials", str(trials), "--max-time", MAX_TIME, "--out", str(out), "--plots", "0",
            "--cluster", addr, *more]


@pytest.mark.timeout(60)
def test_a_job_carries_its_scenario_so_a_worker_needs_no_copy_of_the_file(scn, tmp_path):
    (job,) = ex.plan([scn], 1, 0)
    away = ex.Job(str(tmp_path / "not_here.yaml"), job.scenario, job.scenario_class, job.start, job.trial, job.seed,
                  job.text)
    rec = ex.run_job(away, "inproc", 2.0, None, 60.0)
    assert rec["failure"] != "error" and rec["scenario"] == "one_start", rec.get("error")
    assert ex.run_job(job, "inproc", 2.0, None, 60.0)["trajectory_sha256"] == rec["trajectory_sha256"]


@pytest.mark.timeout(400)
def test_a_worker_killed_mid_trial_has_its_trial_rerun_and_the_records_are_a_local_runs(scn, cluster, local,
                                                                                          tmp_path):
    addr, client = cluster
    doomed = _start(["cluster", "worker", addr, "--nworkers", "1", "--host", "127.0.0.1", "--name", "doomed"],
                    open(tmp_path / "doomed.log", "w"))
    try:
        wait_until(lambda: len(client.scheduler_info()["workers"]) == 2, 90, "the second worker joining")
        (w_doomed,) = [a for a, w in client.scheduler_info()["workers"].items() if w["name"] == "doomed-0"]
        out = tmp_path / "exp"
        exp = subprocess.Popen(qnav_cmd(*_experiment(scn, out, addr, "--quiet")), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, cwd=ROOT)

        def executing(dask_worker):
            return [ts.key for ts in dask_worker.state.executing]

        # the doomed worker is in the middle of a trial: it dies, nanny and all, as a machine that goes away
        running = wait_until(lambda: client.run(executing, workers=[w_doomed]).get(w_doomed), 240,
                             "a trial running on the doomed worker")
        os.killpg(doomed.pid, signal.SIGKILL)
        doomed.wait()
        out_s, err = exp.communicate(timeout=300)
        assert exp.returncode == 0, err[-3000:]
        assert running and w_doomed not in client.scheduler_info()["workers"]
    finally:
        _end(doomed)
    recs = ex.read_records(str(out / "trials.jsonl"))
    assert sorted(r["trial"] for r in recs) == list(range(TRIALS))  # every trial, once
    assert all(r["failure"] != "error" for r in recs), [r.get("error") for r in recs]
    assert canonical_records(out / "trials.jsonl") == canonical_records(local)  # the local pool's records, but for wall_time_s


@pytest.mark.timeout(400)
def test_ctrl_c_cancels_the_trials_and_resume_finishes_them(scn, cluster, local, tmp_path):
    addr, client = cluster
    out = tmp_path / "exp"
    n = 3 * TRIALS  # enough that some are still to run when the first record is in (4 all ended before Ctrl-C)
    exp = subprocess.Popen(qnav_cmd(*_experiment(scn, out, addr, "--quiet", trials=n)), stdout=subprocess.PIPE,
                           stderr=subprocess.PIPE, text=True, cwd=ROOT)
    wait_until(lambda: ex.read_records(str(out / "trials.jsonl")), 240, "the first trial's record")
    exp.send_signal(signal.SIGINT)
    _, err = exp.communicate(timeout=60)
    assert exp.returncode == 130, err[-3000:]
    assert "interrupted:" in err and "--resume" in err, err[-3000:]
    kept = ex.read_records(str(out / "trials.jsonl"))
    assert 1 <= len(kept) < n

    def tasks(dask_scheduler):
        return len(dask_scheduler.tasks)

    wait_until(lambda: client.run_on_scheduler(tasks) == 0, 60, "the scheduler dropping the cancelled trials")
    r = subprocess.run(qnav_cmd(*_experiment(scn, out, addr, "--quiet", "--resume", trials=n)), capture_output=True,
                       text=True, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    recs = ex.read_records(str(out / "trials.jsonl"))
    assert recs[:len(kept)] == kept
    assert sorted(x["trial"] for x in recs) == list(range(n))
    first = out / "first.jsonl"  # the trials the local pool ran too
    first.write_text("".join(json.dumps(x) + "\n" for x in recs if x["trial"] < TRIALS))
    assert canonical_records(first) == canonical_records(local)


@pytest.mark.timeout(200)
def test_a_scheduler_that_dies_ends_the_experiment_with_one_line(scn, tmp_path):
    from distributed import Client

    log = tmp_path / "scheduler.log"
    sched = _start(["cluster", "scheduler", "--host", "127.0.0.1", "--port", "0", "--http-port", "0"],
                   open(log, "w"))
    try:
        addr = wait_until(lambda: re.search(r"scheduler at (tcp://\S+):", log.read_text()), 60,
                          "the scheduler printing its address").group(1)
        out = tmp_path / "exp"
        # no worker: the trials wait on the scheduler, which then dies
        exp = subprocess.Popen(qnav_cmd(*_experiment(scn, out, addr, "--quiet")), stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True, cwd=ROOT)
        with Client(addr, timeout=30, set_as_default=False) as client:
            wait_until(lambda: client.run_on_scheduler(lambda dask_scheduler: len(dask_scheduler.tasks)) == TRIALS,
                       120, "the trials queued on the scheduler")
        os.killpg(sched.pid, signal.SIGKILL)
        _, err = exp.communicate(timeout=120)
    finally:
        _end(sched)
    lines = err.strip().splitlines()
    assert exp.returncode == 1, err[-3000:]
    assert lines[-1].startswith(f"qnav experiment: lost the scheduler at {addr}") and "--resume" in lines[-1]
    assert all(line.startswith("qnav experiment: ") for line in lines), err[-3000:]  # no Dask traceback
    assert ex.read_records(str(out / "trials.jsonl")) == []


@pytest.mark.timeout(300)
def test_tune_on_the_cluster_scores_as_the_local_pool(scn, cluster, tmp_path):
    addr, _ = cluster
    args = ["--budget", "2", "--popsize", "2", "--trials", "1", "--max-time", "4", "--quiet", "--json"]
    r = subprocess.run(qnav_cmd("tune", scn, "--out", str(tmp_path / "c"), "--cluster", addr, *args),
                       capture_output=True, text=True, cwd=ROOT, timeout=240)
    assert r.returncode == 0, r.stderr[-3000:]
    tune.run_tune([scn], budget=2, popsize=2, trials=1, max_time=4.0, workers=1, out=str(tmp_path / "l"),
                  quiet=True)

    def evals(d):
        return [{k: v for k, v in e.items() if k not in ("finished", "wall_s")}
                for e in tune.read_jsonl(str(d / "evals.jsonl"))]

    assert [e["eval"] for e in evals(tmp_path / "c")] == [0, 1]
    assert evals(tmp_path / "c") == evals(tmp_path / "l")
    assert canonical_records(tmp_path / "c" / "trials.jsonl") == canonical_records(tmp_path / "l" / "trials.jsonl")


@pytest.mark.timeout(120)
def test_a_wrong_scheduler_address_is_one_line_and_touches_nothing(scn, cluster, tmp_path, capsys):
    from services.cli import main

    out = tmp_path / "exp"
    out.mkdir()
    (out / "trials.jsonl").write_text('{"scenario": "one_start", "start": 0, "seed": 1, "trial": 0}\n')
    before = (out / "trials.jsonl").read_bytes()
    for addr, why in (("tcp://127.0.0.1:1", "no Dask scheduler answered"), ("ftp://lab1", "tcp://HOST:PORT"),
                      ("tcp://lab1:http", "not a scheduler address")):
        rc = main(["experiment", scn, "--trials", "1", "--out", str(out), "--plots", "0", "--overwrite",
                   "--cluster", addr])
        err = capsys.readouterr().err.strip()
        assert rc == 2 and len(err.splitlines()) == 1 and why in err, (addr, err)
        assert err.startswith("qnav experiment: ")
    assert (out / "trials.jsonl").read_bytes() == before
    r = subprocess.run(qnav_cmd("cluster", "worker", "tcp://127.0.0.1:1", "--death-timeout", "3"),
                       capture_output=True, text=True, cwd=ROOT, timeout=90)
    assert r.returncode != 0
    lines = [x for x in r.stderr.splitlines() if x.startswith("qnav cluster worker:")]
    assert len(lines) == 1 and "no Dask scheduler at tcp://127.0.0.1:1" in lines[0], r.stderr[-2000:]
    # the command's own line ends the output; Dask's log lines are not its error
    assert r.stderr.strip().splitlines()[-1] == lines[0], r.stderr[-2000:]
    # a scheduler on a port in use (the cluster's)
    port = cluster[0].rsplit(":", 1)[1]
    r = subprocess.run(qnav_cmd("cluster", "scheduler", "--host", "127.0.0.1", "--port", port, "--http-port", "0"),
                       capture_output=True, text=True, cwd=ROOT, timeout=90)
    assert r.returncode == 2, r.stderr[-2000:]
    assert r.stderr.strip().splitlines()[-1] == f"qnav cluster scheduler: cannot listen on 127.0.0.1:{port} " \
                                                "(Address already in use)", r.stderr[-2000:]
