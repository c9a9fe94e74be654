"""services.lab.cluster without a cluster: scheduler addresses, the code
fingerprint a worker is checked against, and a job carrying its scenario."""
from __future__ import annotations

import os

import pytest

from services.lab import cluster, experiment as ex
from services.runtime.errors import QnavError
from sim.scenario import SCENARIO_DIR


@pytest.mark.parametrize("given, want", [
    ("lab1", "tcp://lab1:8786"),
    ("lab1:9000", "tcp://lab1:9000"),
    ("tcp://10.0.0.5:8786", "tcp://10.0.0.5:8786"),
    (" tcp://lab1:8786/ ", "tcp://lab1:8786"),
    ("tls://lab1:8786", "tls://lab1:8786"),
    ("tcp://[::1]:8786", "tcp://[::1]:8786"),
])
def test_scheduler_addresses(given, want):
    assert cluster.normalise_address(given) == want


@pytest.mark.parametrize("given, why", [
    ("", "empty"), ("ftp://lab1", "not ftp://"), ("tcp://lab1:http", "not a scheduler address"),
    ("tcp://lab1:0", "not a scheduler address"), ("tcp://lab1:70000", "not a scheduler address"),
    ("tcp://:8786", "not a scheduler address"),
])
def test_bad_scheduler_addresses_are_one_line(given, why):
    with pytest.raises(QnavError) as e:
        cluster.normalise_address(given)
    assert why in str(e.value) and "\n" not in str(e.value)


def test_the_fingerprint_is_the_code_and_a_task_with_another_is_refused():
    fp = cluster.fingerprint()
    assert len(fp) == 16 and fp == cluster.fingerprint()
    assert cluster._task(fp, len, "abc") == 3
    with pytest.raises(cluster.CodeMismatch, match="other qnav code"):
        cluster._task("0" * 16, len, "abc")


def test_plan_gives_every_job_its_scenario_text():
    path = os.path.join(SCENARIO_DIR, "class1_single.yaml")
    jobs = ex.plan([path], 2, 0)
    with open(path) as f:
        text = f.read()
    assert len(jobs) == 8 and all(j.text == text for j in jobs)
    # the text is not part of a job's identity, nor of its repr
    assert jobs[0] == ex.Job(jobs[0].path, jobs[0].scenario, jobs[0].scenario_class, jobs[0].start, jobs[0].trial,
                             jobs[0].seed) and "text" not in repr(jobs[0])
