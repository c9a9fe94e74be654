"""End to end: a robot reaches a landmark, in one process and over Zenoh."""
from __future__ import annotations

import json
import math
import os
import subprocess
import threading
import time

import pytest

from schemas import keys
from schemas.messages import Decision, Odometry
from services.launch import registry
from services.runtime.bus import ZenohBus
from services.launch.supervisor import Supervisor, qnav_cmd
from sim.scenario import load_scenario
from services.launch.trial import free_port, run_trial, wait_port

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CLASS1 = os.path.join(ROOT, "sim", "scenarios", "class1_single.yaml")
N_STARTS = len(load_scenario(CLASS1).starts)


@pytest.mark.parametrize("start", range(N_STARTS))
def test_class1_reaches_target_inproc(start):
    rec = run_trial(CLASS1, start=start, seed=start, mode="inproc", max_time=60, timeout=120)
    assert rec["reached"], rec
    assert rec["failure"] is None and rec["final_distance_m"] <= 0.6
    assert rec["winning_bids"]["motion"].get("target_tracker", 0) > 0


@pytest.mark.timeout(240)
@pytest.mark.parametrize("start", range(N_STARTS))
def test_class1_reaches_target_over_zenoh(start):
    rec = run_trial(CLASS1, start=start, seed=start, mode="zenoh", max_time=60, timeout=180)
    assert rec["reached"], rec


@pytest.mark.timeout(240)
def test_same_seed_gives_byte_identical_trajectory_inproc_and_over_zenoh():
    a = run_trial(CLASS1, start=1, seed=42, mode="inproc", max_time=60)
    b = run_trial(CLASS1, start=1, seed=42, mode="zenoh", max_time=60, timeout=180)
    c = run_trial(CLASS1, start=1, seed=43, mode="inproc", max_time=60)
    assert a["trajectory_sha256"] == b["trajectory_sha256"]
    assert a["winning_bids"] == b["winning_bids"] and a["sim_time_s"] == b["sim_time_s"]
    assert c["trajectory_sha256"] != a["trajectory_sha256"]  # the seed matters


def test_run_cli_json_record(tmp_path):
    out = subprocess.run(qnav_cmd("run", CLASS1, "--start", "0", "--json", "--out", str(tmp_path)),
                         capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    rec = json.loads(out.stdout.strip().splitlines()[-1])
    for k in ("scenario", "class", "start", "seed", "mode", "reached", "failure", "sim_time_s", "wall_time_s",
              "path_length_m", "final_distance_m", "collisions", "diverting_targets", "winning_bids",
              "trajectory_sha256"):
        assert k in rec
    assert rec["class"] == 1 and rec["reached"] is True
    assert json.load(open(tmp_path / "trial.json")) == rec


def test_bad_scenario_file_names_file_and_key(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text(open(CLASS1).read().replace("target: 21", "target: 99"))
    out = subprocess.run(qnav_cmd("run", str(bad)), capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert out.returncode == 2
    assert "bad.yaml" in out.stderr and "target" in out.stderr


@pytest.mark.timeout(240)
def test_killing_target_tracker_stops_robot_and_restart_resumes(tmp_path):
    """Real time, every service its own process: SIGKILL the Target Tracker
    mid-run; its bids go stale, the base's watchdog stops the robot, nothing
    else crashes; a new Target Tracker resumes the run to the target."""
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor(log_dir=str(tmp_path / "logs"))
    bus = None
    record = tmp_path / "trial.json"
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        from services.launch.config import scenario_params

        sp = scenario_params(load_scenario(CLASS1))

        def start(name):
            p = json.dumps(sp.get(name, {}))
            sup.start(name, qnav_cmd("service", name, "--connect", ep, "--clock", "realtime", "--params-json", p))

        for s in registry.DEFAULT_SERVICES:
            start(s)
        speeds: list[tuple[float, float]] = []
        lock = threading.Lock()
        bus = ZenohBus(connect=[ep])

        def on_odom(k, p, a):
            m = Odometry.model_validate_json(p)
            v = math.hypot(0.5 * (m.dx.lo[-1] + m.dx.hi[-1]), 0.5 * (m.dy.lo[-1] + m.dy.hi[-1])) / max(m.dt, 1e-3)
            with lock:
                speeds.append((time.monotonic(), v))

        bus.subscribe(keys.key("r1", "base", "odom"), on_odom)
        tt_wins: list[float] = []

        def on_decision(k, p, a):
            d = Decision.model_validate_json(p)
            if d.resource == "motion" and d.origin == "target_tracker":
                with lock:
                    tt_wins.append(d.stamp)

        bus.subscribe(keys.key("r1", "coordinator", "decision"), on_decision)
        time.sleep(1.0)  # services up
        sup.start("sim", qnav_cmd("sim", CLASS1, "--start", "0", "--connect", ep, "--clock", "realtime",
                                  "--max-time", "90", "--record", str(record)))

        def speed_now(window=0.25):
            now = time.monotonic()
            with lock:
                vs = [v for t, v in speeds if t > now - window]
            return max(vs) if vs else None

        end = time.monotonic() + 30
        while time.monotonic() < end and not (speed_now() or 0) > 0.15:
            time.sleep(0.05)
        assert (speed_now() or 0) > 0.15, "the robot never started moving"
        time.sleep(1.0)
        sup.stop("target_tracker", sig=9)
        t_kill = time.monotonic()
        t_kill_wall = time.time()
        stopped_at = None
        while time.monotonic() < t_kill + 4.0:
            v = speed_now(0.15)
            if v is not None and v < 0.01:
                stopped_at = time.monotonic()
                break
            time.sleep(0.02)
        assert stopped_at is not None, "the robot did not stop after the Target Tracker died"
        # its bids went stale within their time-to-live (0.5 s, plus one decision period)
        with lock:
            last_win = max(tt_wins)
        assert last_win - t_kill_wall <= 0.5 + 0.15, last_win - t_kill_wall
        # then the base's watchdog (0.3 s) and its deceleration; generous for a loaded CI machine
        assert stopped_at - t_kill < 3.0, stopped_at - t_kill
        time.sleep(1.0)
        assert (speed_now(0.5) or 0) < 0.01, "the robot moved with no Target Tracker"
        assert sup.poll() == {}, f"a service crashed: {sup.poll()}"
        start("target_tracker")
        sim = sup.children["sim"].proc
        rc = sim.wait(timeout=120)
        assert rc == 0, open(sup.children["sim"].log_path).read()[-2000:]
        rec = json.loads(record.read_text())
        assert rec["reached"] is True
        assert {n for n in sup.poll() if n != "sim"} == set(), f"a service crashed: {sup.poll()}"
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()


SCENARIO_DIR = os.path.join(ROOT, "sim", "scenarios")
CLASS23 = [(name, s) for name in ("class2_small_obstacles", "class3_landmarks", "class3_landmarks_b")
           for s in range(len(load_scenario(os.path.join(SCENARIO_DIR, name + ".yaml")).starts))]


@pytest.mark.timeout(240)
@pytest.mark.parametrize("name,start", CLASS23, ids=[f"{n}-{s}" for n, s in CLASS23])
def test_classes_2_and_3_reach_the_target_inproc(name, start):
    rec = run_trial(os.path.join(SCENARIO_DIR, name + ".yaml"), start=start, seed=0, mode="inproc", max_time=120,
                    timeout=200)
    assert rec["reached"], rec


CLASS4 = [(name, s) for name in ("class4_walls", "class4_walls_b")
          for s in range(len(load_scenario(os.path.join(SCENARIO_DIR, name + ".yaml")).starts))]


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name,start", CLASS4, ids=[f"{n}-{s}" for n, s in CLASS4])
def test_class4_walls_are_found_mapped_and_gone_round(name, start):
    """Paper 7.1.4: the walls block the way; the Pilot finds them from bumps,
    the map gives them infinite cost, diverting targets lead round them."""
    from schemas.messages import MapSnapshot

    snaps = []
    rec = run_trial(os.path.join(SCENARIO_DIR, name + ".yaml"), start=start, seed=0, mode="inproc", max_time=300,
                    timeout=280, taps=[("qnav/*/map_manager/snapshot",
                                        lambda k, p, a: snaps.append(MapSnapshot.model_validate_json(p)))])
    assert rec["reached"], rec
    assert rec["diverting_targets"] >= 1
    last = snaps[-1]
    assert last.blocked, "no blocked edge in the map"
    inf_arcs = {frozenset(a.edge) for a in last.arcs if a.cost is None}
    assert {frozenset(e) for e in last.blocked} & inf_arcs, "a blocked edge without an infinite-cost arc"


@pytest.mark.timeout(300)
def test_class4_over_zenoh_is_the_same_trial_as_inproc():
    path = os.path.join(SCENARIO_DIR, "class4_walls_b.yaml")
    a = run_trial(path, start=2, seed=0, mode="inproc", max_time=150)
    b = run_trial(path, start=2, seed=0, mode="zenoh", max_time=150, timeout=280)
    assert b["reached"] and b["diverting_targets"] >= 1 and a["trajectory_sha256"] == b["trajectory_sha256"]


@pytest.mark.timeout(300)
def test_class3_over_zenoh_is_the_same_trial_as_inproc():
    path = os.path.join(SCENARIO_DIR, "class3_landmarks.yaml")
    a = run_trial(path, start=2, seed=0, mode="inproc", max_time=60)
    b = run_trial(path, start=2, seed=0, mode="zenoh", max_time=60, timeout=240)
    assert b["reached"] and a["trajectory_sha256"] == b["trajectory_sha256"]


@pytest.mark.timeout(300)
def test_killing_each_navigation_agent_in_turn_the_robot_still_reaches_the_target(tmp_path):
    """Real time, class 3: SIGKILL each navigation agent in turn mid-run and
    start a new one; no other service crashes and the robot reaches the target."""
    from services.launch.config import scenario_params

    path = os.path.join(SCENARIO_DIR, "class3_landmarks.yaml")
    sp = scenario_params(load_scenario(path))
    port = free_port()
    ep = f"tcp/127.0.0.1:{port}"
    sup = Supervisor(log_dir=str(tmp_path / "logs"))
    record = tmp_path / "trial.json"
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)

        def start(name):
            sup.start(name, qnav_cmd("service", name, "--connect", ep, "--clock", "realtime",
                                     "--params-json", json.dumps(sp.get(name, {}))))

        for s in registry.DEFAULT_SERVICES:
            start(s)
        time.sleep(1.5)
        sup.start("sim", qnav_cmd("sim", path, "--start", "2", "--connect", ep, "--clock", "realtime",
                                  "--max-time", "150", "--record", str(record)))
        time.sleep(9.0)  # past the initial scan: the robot is under way
        for victim in ("target_tracker", "risk_manager", "rescuer", "map_manager", "communicator"):
            sup.stop(victim, sig=9)
            time.sleep(1.0)
            assert set(sup.poll()) <= {"sim"}, f"a service crashed when {victim} died: {sup.poll()}"
            start(victim)
            time.sleep(2.0)
        rc = sup.children["sim"].proc.wait(timeout=200)
        rec = json.loads(record.read_text())
        assert rc == 0 and rec["reached"] is True, rec
        assert set(sup.poll()) == {"sim"}, f"a service crashed: {sup.poll()}"
    finally:
        sup.stop_all()


@pytest.mark.timeout(120)
def test_a_lockstep_run_fails_instead_of_hanging_when_a_participant_dies(tmp_path):
    """Over Zenoh in lockstep the clock waits for every participant: when one
    dies the run must end, failed, not wait forever."""
    import threading

    from services.launch.supervisor import Supervisor as Sup

    killed = {}
    real_start = Sup.start

    def start(self, name, cmd):
        child = real_start(self, name, cmd)
        if name == "risk_manager":
            def kill_later():
                time.sleep(4.0)
                child.proc.kill()
                killed["t"] = time.monotonic()
            threading.Thread(target=kill_later, daemon=True).start()
        return child

    Sup.start = start
    try:
        rec = run_trial(os.path.join(SCENARIO_DIR, "class3_landmarks.yaml"), start=2, seed=0, mode="zenoh",
                        max_time=60, timeout=100)
    finally:
        Sup.start = real_start
    assert "t" in killed
    assert rec["reached"] is False and rec["failure"] == "aborted"
    assert time.monotonic() - killed["t"] < 20
