"""End to end: a robot reaches a landmark, in one process and over Zenoh, in
lockstep (real time with services killed and restarted:
tests/system/test_realtime_faults.py)."""
from __future__ import annotations

import json
import os
import subprocess
import threading
import time

import pytest

from schemas import keys
from services.launch.supervisor import qnav_cmd
from services.launch.trial import run_trial
from services.runtime.bus import ZenohBus
from sim.scenario import load_scenario
from tests.support.paths import CLASS1, ROOT, SCENARIO_DIR
from tests.support.zenoh import Alive

N_STARTS = len(load_scenario(CLASS1).starts)


@pytest.mark.parametrize("start", range(N_STARTS))
def test_class1_reaches_target_inproc(start):
    rec = run_trial(CLASS1, start=start, seed=start, mode="inproc", max_time=60, timeout=120)
    assert rec["reached"], rec
    assert rec["failure"] is None and rec["final_distance_m"] <= 0.6
    assert rec["winning_bids"]["motion"].get("target_tracker", 0) > 0


@pytest.mark.timeout(240)
def test_class1_reaches_target_over_zenoh():
    """The README's demo start; start 1 over Zenoh is the equality test below,
    every start in process above."""
    rec = run_trial(CLASS1, start=0, seed=0, mode="zenoh", max_time=60, timeout=180)
    assert rec["reached"], rec


@pytest.mark.timeout(240)
def test_same_seed_gives_byte_identical_trajectory_inproc_and_over_zenoh():
    a = run_trial(CLASS1, start=1, seed=42, mode="inproc", max_time=60)
    b = run_trial(CLASS1, start=1, seed=42, mode="zenoh", max_time=60, timeout=180)
    c = run_trial(CLASS1, start=1, seed=43, mode="inproc", max_time=60)
    assert b["reached"], b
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


# one start of each shipped scenario of classes 2-4 (every start, several seeds, is Table 1:
# `qnav experiment sim/scenarios/*.yaml`, in the README): the mechanisms, end to end
CLASS23 = [("class2_small_obstacles", 0), ("class3_landmarks", 1), ("class3_landmarks_b", 2)]


@pytest.mark.timeout(240)
@pytest.mark.parametrize("name,start", CLASS23, ids=[f"{n}-{s}" for n, s in CLASS23])
def test_classes_2_and_3_reach_the_target_inproc(name, start):
    rec = run_trial(os.path.join(SCENARIO_DIR, name + ".yaml"), start=start, seed=0, mode="inproc", max_time=120,
                    timeout=200)
    assert rec["reached"], rec


# (class4_walls_b from starts 0 and 1 now goes round its walls on the bumps alone, seed 0: the Visual Memory
# keeps them, and the metric route goes round them, before the Pilot has two contacts along one map edge)
CLASS4 = [("class4_walls", 0), ("class4_walls_b", 2)]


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
    assert snaps[-1].blocked, "no blocked edge in the map"
    # while both its landmarks are in the map, a blocked edge's arc costs infinity (by the end of the trial
    # they may have been dropped from the map, no longer located)
    assert any({frozenset(e) for e in s.blocked} & {frozenset(a.edge) for a in s.arcs if a.cost is None}
               for s in snaps), "a blocked edge never had an infinite-cost arc"


@pytest.mark.timeout(300)
def test_class4_over_zenoh_is_the_same_trial_as_inproc():
    """The first 90 simulated seconds (walls bumped, diverting targets
    taken): the same trajectory bit for bit; reaching the target in process
    is test_class4_walls_are_found_mapped_and_gone_round."""
    path = os.path.join(SCENARIO_DIR, "class4_walls_b.yaml")
    a = run_trial(path, start=2, seed=0, mode="inproc", max_time=90)
    b = run_trial(path, start=2, seed=0, mode="zenoh", max_time=90, timeout=280)
    assert b["diverting_targets"] == a["diverting_targets"] and b["winning_bids"] == a["winning_bids"]
    assert a["trajectory_sha256"] == b["trajectory_sha256"] and a["collisions"] == b["collisions"]


@pytest.mark.timeout(300)
def test_class3_over_zenoh_is_the_same_trial_as_inproc():
    path = os.path.join(SCENARIO_DIR, "class3_landmarks.yaml")
    a = run_trial(path, start=2, seed=0, mode="inproc", max_time=60)
    b = run_trial(path, start=2, seed=0, mode="zenoh", max_time=60, timeout=240)
    assert b["reached"] and a["trajectory_sha256"] == b["trajectory_sha256"]


@pytest.mark.timeout(120)
def test_a_lockstep_run_fails_instead_of_hanging_when_a_participant_dies(tmp_path):
    """Over Zenoh in lockstep the clock waits for every participant: when one
    dies the run must end, failed, not wait forever.  The Risk Manager is
    killed once it is alive and has finished a tick (the run is under way),
    however long it took to start."""
    from services.launch.supervisor import Supervisor as Sup

    killed: dict[str, float] = {}
    errors: list[str] = []
    real_start = Sup.start

    def kill_when_under_way(child, endpoint):
        bus = ZenohBus(connect=[endpoint])
        try:
            ticked = threading.Event()
            bus.subscribe(keys.key("r1", "risk_manager", "done"), lambda k, p, a: ticked.set())
            Alive(bus).wait_up("risk_manager", timeout=60)
            assert ticked.wait(60), "the Risk Manager never finished a tick"
            child.proc.kill()
            killed["t"] = time.monotonic()
        except Exception as e:  # reported by the test below
            errors.append(repr(e))
        finally:
            bus.close()

    def start(self, name, cmd, **kw):
        child = real_start(self, name, cmd, **kw)
        if name == "risk_manager":
            endpoint = cmd[cmd.index("--connect") + 1]
            threading.Thread(target=kill_when_under_way, args=(child, endpoint), daemon=True).start()
        return child

    Sup.start = start
    try:
        rec = run_trial(os.path.join(SCENARIO_DIR, "class3_landmarks.yaml"), start=2, seed=0, mode="zenoh",
                        max_time=60, timeout=100)
    finally:
        Sup.start = real_start
    assert "t" in killed, errors
    assert rec["reached"] is False and rec["failure"] == "aborted"
    assert time.monotonic() - killed["t"] < 20
