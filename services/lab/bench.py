"""``qnav bench``: benchmarks that print measured figures.

* ``latency`` - end to end, from a camera frame published by the simulator
  to the motion command that reacts to it (and ``reaction_median_ms``, from
  the first frame showing the change, which includes Vision's confirmation
  over two frames), over Zenoh with every service a
  separate real-time process, next to the raw Zenoh round trip through the
  same router measured in the same run, and the peak resident memory of
  every service process.
* ``vision`` - see :mod:`services.lab.bench_vision`.
* ``map`` - see :mod:`services.lab.bench_map`.
* ``flood`` - see :mod:`services.lab.bench_flood`: 50,000 garbage messages on
  one key against a running class-3 trial.
* ``swap`` - see :mod:`services.lab.bench_swap`: ``qnav swap`` on a running
  stack, with and without the warm spare.
"""
from __future__ import annotations

from services.runtime.errors import QnavError

import json
import math
import os
import statistics
import sys
import threading
import time

BENCHES: dict[str, str] = {
    "latency": "services.lab.bench:bench_latency",
    "vision": "services.lab.bench_vision:run_bench",
    "map": "services.lab.bench:bench_map",
    "sim": "services.lab.experiment:bench_sim",
    "flood": "services.lab.bench_flood:bench_flood",
    "swap": "services.lab.bench_swap:bench_swap",
}


def run_benches(names: list[str] | None, quick: bool = False) -> dict[str, dict]:
    import importlib

    out = {}
    for name in names or list(BENCHES):
        if name not in BENCHES:
            raise QnavError(f"unknown benchmark {name!r}; known: {', '.join(BENCHES)}")
        mod, _, fn = BENCHES[name].partition(":")
        out[name] = getattr(importlib.import_module(mod), fn)(quick=quick)
    return out


def bench_map(quick: bool = False) -> dict:
    """The Map Manager library's figures (:mod:`services.lab.bench_map`)
    and, in simulation, how often the fuzzy location of a landmark the camera
    does not see (remembered or computed) holds the truth."""
    from services.lab.bench_map import run_bench

    out = run_bench(quick=quick)
    out.update(map_containment_in_simulation(quick=quick))
    return out


def map_containment_in_simulation(quick: bool = False) -> dict:

    from schemas.messages import Sightings
    from services.core.fuzzy import Fuzzy, polar_to_cartesian
    from sim.scenario import SCENARIO_DIR, load_scenario
    from services.launch.trial import DT, run_trial

    runs = [("class3_landmarks.yaml", 0), ("class3_landmarks_b.yaml", 1)]
    if not quick:
        runs += [("class3_landmarks.yaml", 2), ("class4_walls.yaml", 0)]
    inside = total = 0
    for name, start in runs:
        sc = load_scenario(os.path.join(SCENARIO_DIR, name))
        box: dict = {}
        seen_now: dict[int, set] = {}

        def tap(k, p, a):
            if not k.endswith("/sightings") and not k.endswith("map_manager/locations"):
                return
            m = Sightings.model_validate_json(p)
            t = round(m.stamp / DT)
            if k.endswith("vision/sightings"):
                seen_now[t] = {s.code for s in m.sightings}
                return
            if not k.endswith("map_manager/locations"):
                return
            traj = box["ref"].driver.trajectory
            # the locations at tick t come from a viewframe moved by odometry up to tick t-2
            x, y, th = traj[max(0, min(len(traj) - 1, t - 2))]
            recent = seen_now.get(t - 1, set()) | seen_now.get(t - 2, set())
            nonlocal inside, total
            for s in m.sightings:
                if s.code in recent:
                    continue  # seen by the camera: not what this measures
                lm = sc.landmark(s.code)
                c, sn = math.cos(th), math.sin(th)
                ex, ey = c * (lm.x - x) + sn * (lm.y - y), -sn * (lm.x - x) + c * (lm.y - y)
                fx, fy = polar_to_cartesian(Fuzzy.from_msg(s.distance), Fuzzy.from_msg(s.heading))
                total += 1
                inside += fx.contains(ex) and fy.contains(ey)

        run_trial(sc, start=start, seed=start, max_time=40 if quick else 90,
                  taps=[("qnav/r1/**", tap)], on_build=lambda ref: box.__setitem__("ref", ref))
    return {"containment_sim": round(inside / total, 4) if total else None, "estimates_sim": total}


def _pct(xs: list[float], q: float) -> float:
    xs = sorted(xs)
    i = min(len(xs) - 1, max(0, int(math.ceil(q * len(xs))) - 1))
    return xs[i]


def peak_rss_mb(pid: int) -> float | None:
    try:
        with open(f"/proc/{pid}/status") as f:
            for line in f:
                if line.startswith("VmHWM:"):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def _echo(endpoint: str) -> int:
    """The far end of the round-trip measurement: answer every ping."""
    import signal

    from services.runtime.bus import ZenohBus

    bus = ZenohBus(connect=[endpoint])
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        bus.subscribe("qnav/bench/ping", lambda k, p, a: bus.publish("qnav/bench/pong", p))
        bus.declare_alive("qnav/bench/alive/echo")
        while not stop.wait(0.2):
            pass
    finally:
        bus.close()
    return 0


def bench_latency(quick: bool = False) -> dict:
    from schemas import keys
    from schemas import label as L
    from schemas.messages import CameraFrameHeader, CameraState, MotionCommand
    from services.runtime.bus import ZenohBus
    from services.launch.supervisor import Supervisor, qnav_cmd
    from sim.camera import Camera

    services = ("coordinator", "communicator", "pilot", "vision", "visual_memory", "target_tracker")
    n_switch = 30 if quick else 120
    n_ping = 200 if quick else 1000
    sup = Supervisor()
    bus = None
    try:
        ep = sup.start_router()
        params = {"target_tracker": {"target": 5}}
        for s in services:
            sup.start(s, qnav_cmd("service", s, "--connect", ep, "--clock", "realtime",
                                  "--params-json", json.dumps(params.get(s, {}))))
        sup.start("echo", [sys.executable, "-m", "services.lab.bench", "echo", ep])
        bus = ZenohBus(connect=[ep])
        alive: set[str] = set()
        bus.watch_alive("qnav/**", lambda k, up: (alive.add if up else alive.discard)(k))
        want = {keys.alive_key("r1", s) for s in services} | {"qnav/bench/alive/echo"}
        end = time.monotonic() + 60
        while not want <= alive and time.monotonic() < end:
            time.sleep(0.05)
        if not want <= alive:
            raise RuntimeError(f"services not alive: {sorted(want - alive)}")

        # raw round trip through the same router
        pongs: dict[bytes, float] = {}
        got = threading.Event()
        bus.subscribe("qnav/bench/pong", lambda k, p, a: (pongs.__setitem__(p, time.perf_counter()), got.set()))
        rtt = []
        for i in range(n_ping + 20):
            tag = str(i).encode()
            got.clear()
            t0 = time.perf_counter()
            bus.publish("qnav/bench/ping", tag)
            if got.wait(1.0) and tag in pongs:
                if i >= 20:
                    rtt.append((pongs[tag] - t0) * 1e3)
        # end to end: the target landmark alternates left and right of the view;
        # the reaction is the first velocity command that turns towards its new side
        cam = Camera(world_seed=1)
        frames = {}
        for side in (+1, -1):
            bearing = math.radians(12.0) * side
            frames[side] = cam.render(0.0, 0.0, L.CAMERA_HEIGHT, 0.0, 0.0,
                                      [(5, 2.0 * math.cos(bearing), 2.0 * math.sin(bearing), 1.0, 0.30)], [],
                                      rng=None).tobytes()
        # Vision reports a label once it is confirmed over frames (the paper's
        # guard), so the first frame of the new side is not reported yet: the
        # end-to-end latency runs from the frame the reaction answers (the last
        # one published before it), the reaction time from the first changed frame
        state = {"side": 0, "t_pub": 0.0, "t_last": 0.0, "done": True}
        e2e: list[float] = []
        reaction: list[float] = []
        lock = threading.RLock()  # publish_frame runs both with and without it held

        def on_cmd(k, p, a):
            t = time.perf_counter()
            cmd = MotionCommand.model_validate_json(p)
            with lock:
                if not state["done"] and cmd.w * state["side"] > 0:
                    e2e.append((t - state["t_last"]) * 1e3)
                    reaction.append((t - state["t_pub"]) * 1e3)
                    state["done"] = True

        bus.subscribe(keys.key("r1", "pilot", "cmd_vel"), on_cmd)
        seq = 0
        fkey = keys.key("r1", "base", "frame")
        skey = keys.key("r1", "base", "camera_state")
        hdr = dict(width=L.IMAGE_W, height=L.IMAGE_H, pan=0.0, tilt=0.0, hfov=math.radians(L.CAMERA_HFOV_DEG))

        def publish_frame(side: int) -> float:
            nonlocal seq
            now = time.time()
            h = CameraFrameHeader(stamp=now, sender="base", seq=seq, **hdr)
            bus.publish(skey, CameraState(stamp=now, sender="base", seq=seq, pan=0.0, tilt=0.0).model_dump_json().encode())
            t = time.perf_counter()
            with lock:
                state["t_last"] = t
            bus.publish(fkey, frames[side], h.model_dump_json().encode())
            seq += 1
            return t

        side = 1
        # warm up: let Vision confirm the landmark
        for _ in range(10):
            publish_frame(side)
            time.sleep(0.1)
        for _ in range(n_switch):
            side = -side
            with lock:
                state.update(side=side, done=False)
                state["t_pub"] = publish_frame(side)
            for _ in range(4):  # keep the camera running at 10 Hz on the same side
                time.sleep(0.1)
                publish_frame(side)
        rss = {n: peak_rss_mb(c.proc.pid) for n, c in sup.children.items() if n in services}
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()
    if not e2e or not rtt:
        raise RuntimeError(f"latency bench got {len(e2e)} reactions and {len(rtt)} round trips")
    med_e2e, med_rtt = statistics.median(e2e), statistics.median(rtt)
    return {
        "e2e_median_ms": round(med_e2e, 3),
        "e2e_p99_ms": round(_pct(e2e, 0.99), 3),
        "zenoh_rtt_median_ms": round(med_rtt, 3),
        "zenoh_rtt_p99_ms": round(_pct(rtt, 0.99), 3),
        "ratio_median": round(med_e2e / med_rtt, 2),
        "reaction_median_ms": round(statistics.median(reaction), 3),
        "rss_mb_max": round(max(v for v in rss.values() if v is not None), 1),
        "rss_mb": {k: round(v, 1) for k, v in rss.items() if v is not None},
        "reactions": len(e2e),
        "switches": n_switch,
    }


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "echo":
        sys.exit(_echo(sys.argv[2]))
    raise SystemExit("usage: python -m services.lab.bench echo ENDPOINT")
