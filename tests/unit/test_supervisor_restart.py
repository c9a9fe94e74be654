"""The supervisor's restart policy (systemd Restart=on-failure with back-off
and a start limit), on real short-lived processes with a simulated clock;
and qnav up's live table from status messages."""
from __future__ import annotations

import json
import os
import sys
import time

import pytest

from services.launch.board import Board
from services.launch.supervisor import ON_FAILURE, RestartPolicy, Supervisor, memory
from tests.support.wait import wait_until

FAIL = ["/bin/sh", "-c", "exit 3"]
OK = ["/bin/true"]


def _exited(sup: Supervisor, name: str) -> None:
    wait_until(lambda: sup.children[name].proc.poll() is not None, 10, f"{name} to exit")


def test_a_failing_child_is_restarted_with_doubling_delays_then_failed():
    sup = Supervisor(spare=False)
    pol = RestartPolicy(backoff_s=0.5, backoff_max_s=1.5, burst=3, interval_s=60)
    try:
        sup.start("crasher", FAIL, restart=pol)
        t = 1000.0
        delays = []
        for _ in range(3):
            _exited(sup, "crasher")
            (ev,) = sup.tend(now=t)
            assert ev.what == "restarting" and ev.rc == 3
            delays.append(ev.delay)
            assert sup.tend(now=t + ev.delay - 0.01) == [] and sup.children["crasher"].state == "backoff"
            (ev2,) = sup.tend(now=t + ev.delay)
            assert ev2.what == "restarted" and ev2.pid == sup.children["crasher"].proc.pid
            t += ev.delay + 1.0
        assert delays == [0.5, 1.0, 1.5]  # doubled, capped at backoff_max_s
        _exited(sup, "crasher")
        (ev,) = sup.tend(now=t)
        assert ev.what == "failed" and "too often" in str(ev)
        c = sup.children["crasher"]
        assert c.state == "failed" and c.restarts == 3
        assert sup.tend(now=t + 100) == []  # reported once, never restarted again
    finally:
        sup.stop_all()


def test_restarts_outside_the_interval_do_not_count():
    sup = Supervisor(spare=False)
    pol = RestartPolicy(backoff_s=0.1, burst=1, interval_s=10)
    try:
        sup.start("c", FAIL, restart=pol)
        for t in (0.0, 20.0, 40.0):  # one failure every 20 s: never more than 1 within 10 s
            _exited(sup, "c")
            (ev,) = sup.tend(now=t)
            assert ev.what == "restarting" and ev.delay == 0.1
            (ev,) = sup.tend(now=t + 0.1)
            assert ev.what == "restarted"
    finally:
        sup.stop_all()


def test_a_clean_exit_is_not_restarted_on_failure_but_is_with_always():
    sup = Supervisor(spare=False)
    try:
        sup.start("done", OK, restart=ON_FAILURE)
        sup.start("again", OK, restart=RestartPolicy(mode="always"))
        sup.start("plain", FAIL)
        for n in ("done", "again", "plain"):
            _exited(sup, n)
        evs = {e.name: e for e in sup.tend(now=0.0)}
        assert evs["done"].what == "exited" and evs["done"].rc == 0
        assert evs["plain"].what == "exited" and evs["plain"].rc == 3  # no policy: reported, left down
        assert evs["again"].what == "restarting"
        assert sup.poll() == {"done": 0, "again": 0, "plain": 3}
    finally:
        sup.stop_all()


@pytest.mark.parametrize("kw", [dict(mode="sometimes"), dict(backoff_s=0), dict(burst=0),
                                dict(backoff_s=2, backoff_max_s=1), dict(interval_s=-1)])
def test_bad_policies_are_refused(kw):
    with pytest.raises(ValueError):
        RestartPolicy(**kw)


def test_children_are_told_their_supervisor():
    assert Supervisor().env["QNAV_SUPERVISOR_PID"] == str(os.getpid())


def test_memory_of_this_process():
    m = memory(os.getpid())
    assert m is not None and 0 < m["uss"] <= m["rss"] and m["shared"] >= 0
    assert memory(2 ** 22 + 12345) is None


def test_the_board_shows_state_rates_and_memory(tmp_path):
    sup = Supervisor(spare=False)
    try:
        c = sup.start("coordinator", [sys.executable, "-c", "import time; time.sleep(30)"])
        sup.start("gone", FAIL, restart=RestartPolicy(burst=1))
        board = Board(None, sup)
        rows = {r["name"]: r for r in board.rows()}
        assert rows["coordinator"]["state"] == "starting"  # no status from this pid yet

        def status(n_in, n_out):
            return json.dumps(dict(stamp=time.time(), sender="coordinator", service="coordinator", state="running",
                                   pid=c.proc.pid, clock="realtime", msgs_in=n_in, msgs_out=n_out, rejects=2,
                                   uptime_s=1.0)).encode()

        board.on_status("qnav/r1/coordinator/status", status(10, 5))
        time.sleep(0.05)  # two status messages apart in time: the rate's denominator
        board.on_status("qnav/r1/coordinator/status", status(30, 15))
        board.on_status("qnav/r1/coordinator/status", b"not json")  # ignored
        _exited(sup, "gone")
        sup.tend(now=0.0)
        sup.tend(now=1.0)
        _exited(sup, "gone")
        sup.tend(now=2.0)
        rows = {r["name"]: r for r in board.rows()}
        r = rows["coordinator"]
        assert r["state"] == "running" and r["rejects"] == 2 and r["in_hz"] > r["out_hz"] > 0
        assert r["uss_mb"] > 0 and r["shared_mb"] >= 0
        assert rows["gone"]["state"] == "failed" and rows["gone"]["restarts"] == 1
        sup.children["coordinator~123"] = sup.children.pop("coordinator")  # parked by a swap
        assert {r["name"]: r["state"] for r in board.rows()}["coordinator~123"] == "draining"
        sup.children["coordinator"] = sup.children.pop("coordinator~123")
        from rich.console import Console

        con = Console(file=open(tmp_path / "t.txt", "w"), width=120)
        con.print(board.table())
        con.file.close()
        text = (tmp_path / "t.txt").read_text()
        assert "coordinator" in text and "failed" in text and "USS MB" in text
    finally:
        sup.stop_all()


def test_the_board_shows_each_process_of_a_swap_in_its_own_lifecycle_state():
    """Statuses are kept by service and pid: the new process of a swap and the old one, draining under
    NAME~PID, each show their own state; a lifecycle state wins over the older coarse one."""
    sup = Supervisor(spare=False)
    sleep = [sys.executable, "-c", "import time; time.sleep(30)"]
    try:
        old = sup.start("pilot", sleep).proc.pid
        board = Board(None, sup)

        def status(pid, lifecycle, state):
            return json.dumps(dict(stamp=time.time(), sender="pilot", service="pilot", state=state, lifecycle=lifecycle,
                                   pid=pid, clock="realtime", msgs_in=1, msgs_out=1, rejects=0, uptime_s=1.0)).encode()

        board.on_status("qnav/r1/pilot/status", status(old, "active", "running"))
        assert {r["name"]: r["state"] for r in board.rows()} == {"pilot": "active"}
        sup.children[f"pilot~{old}"] = sup.children.pop("pilot")  # parked by a swap
        new = sup.start("pilot", sleep).proc.pid
        assert {r["name"]: r["state"] for r in board.rows()} == {f"pilot~{old}": "active", "pilot": "starting"}
        board.on_status("qnav/r1/pilot/status", status(new, "starting", "starting"))
        board.on_status("qnav/r1/pilot/status", status(new, "active", "running"))
        board.on_status("qnav/r1/pilot/status", status(old, "draining", "stopping"))
        assert {r["name"]: r["state"] for r in board.rows()} == {f"pilot~{old}": "draining", "pilot": "active"}
        board.on_status("qnav/r1/pilot/status", status(old, "stopped", "stopping"))
        assert {r["name"]: r["state"] for r in board.rows()}[f"pilot~{old}"] == "stopped"
    finally:
        sup.stop_all()
