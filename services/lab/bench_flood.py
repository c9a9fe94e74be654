"""``qnav bench flood``: a flood of garbage against a running robot.

The stack of ``qnav up`` (a router, every service and the simulator as OS
processes, in real time) runs a class-3 trial.  Once the robot moves, a
separate process (the flooder, a plain Zenoh client) publishes
``FLOOD_MESSAGES`` garbage messages as fast as it can on one key, first
``qnav/r1/fuzzer/bid`` (the Coordinator's input), then, a few seconds later,
``qnav/r1/vision/sightings`` (five subscribers).  The garbage is a mix of
random bytes, broken JSON, wrong schemas, NaN, a wrong sender and samples
above the topic's size limit.  Measured:

* ``*_send_s``: how long the flooder took to publish each flood;
* ``*_max_cmd_gap_s``: the largest gap between two of the Pilot's motion
  commands (their stamps, so the gap is the Pilot's own) from a second before
  a flood to three seconds after it, and ``quiet_max_cmd_gap_s`` over the
  rest of the run (the goal: under 0.5 s);
* ``uss_growth_mb``: each process's private memory (USS: the Private_* lines
  of /proc/PID/smaps_rollup) at its highest after the first flood, minus what
  it was just before it (the goal: under 20 MB for every service);
* ``dropped``: what each flooded service's status counts (rejects by reason);
* ``reached``, ``sim_time_s``: the trial's end.
"""
from __future__ import annotations

import json
import math
import os
import random
import subprocess
import sys
import tempfile
import threading
import time

FLOOD_MESSAGES = 50_000
SCENARIO = "class3_landmarks.yaml"
START = 0
KEYS = ("qnav/r1/fuzzer/bid", "qnav/r1/vision/sightings")
WARMUP_S = 4.0      # robot moving before the first flood
BETWEEN_S = 6.0     # from the end of one flood to the next
AFTER_S = 3.0       # a flood's window runs until this long after its last message
MAX_TIME_S = 150.0


def uss_mb(pid: int) -> float | None:
    """Private (unique) memory of a process, MB: Private_Clean + Private_Dirty (+ Private_Hugetlb)."""
    try:
        with open(f"/proc/{pid}/smaps_rollup") as f:
            kb = sum(int(line.split()[1]) for line in f if line.startswith("Private_"))
    except (OSError, ValueError, IndexError):
        return None
    return kb / 1024.0


def garbage(key: str, n: int, seed: int = 14) -> list[tuple[bytes, bytes | None]]:
    """``n`` samples that every subscriber must refuse, each kind in turn (a few hundred distinct ones)."""
    rng = random.Random(seed)
    sender = key.split("/")[2]
    other = "pilot" if sender != "pilot" else "vision"
    kinds = [
        lambda: (rng.randbytes(rng.randint(1, 400)), None),                                     # random bytes
        lambda: (b'{"stamp": 0, "sender": "' + sender.encode() + b'", ' + rng.randbytes(8).hex().encode(), None),
        lambda: (json.dumps({"stamp": rng.random(), "sender": sender, "seq": 1, "x": [1, 2, 3]}).encode(), None),
        lambda: (b'{"stamp": NaN, "sender": "' + sender.encode() + b'", "seq": 0}', None),       # NaN
        lambda: (json.dumps({"stamp": 1.0, "sender": other, "seq": 0}).encode(), None),         # wrong sender
        lambda: (json.dumps([rng.random() for _ in range(50)]).encode(), None),                # not an object
        lambda: (b"[" * 5000, None),                                                            # deep nesting
    ]
    distinct = [kinds[i % len(kinds)]() for i in range(700)]
    big = (b" " * (70 * 1024), None)  # above the 64 KiB of a JSON topic
    return [big if i % 1000 == 999 else distinct[i % len(distinct)] for i in range(n)]


def _flooder(endpoint: str, key: str, n: int, congestion: str = "block") -> int:
    """The flooding process: wait for a subscriber of ``key``, publish ``n`` samples, print the seconds it took.
    ``block``: every sample is delivered, the flooder waits when the subscribers fall behind (the worst case
    for them); ``drop``: zenoh drops what does not fit its queues (the fastest flood)."""
    import zenoh

    from services.runtime.bus import ZenohBus

    samples = garbage(key, n)
    bus = ZenohBus(connect=[endpoint])
    try:
        cc = zenoh.CongestionControl.BLOCK if congestion == "block" else zenoh.CongestionControl.DROP
        pub = bus.session.declare_publisher(key, congestion_control=cc, reliability=zenoh.Reliability.RELIABLE)
        end = time.monotonic() + 20
        while not pub.matching_status.matching and time.monotonic() < end:
            time.sleep(0.02)
        put = pub.put
        t0 = time.perf_counter()
        for p, _ in samples:
            put(p)
        dt = time.perf_counter() - t0
        print(json.dumps({"key": key, "sent": n, "send_s": round(dt, 4)}), flush=True)
    finally:
        bus.close()
    return 0


def _max_gap(stamps: list[float], lo: float, hi: float) -> float | None:
    inside = [t for t in stamps if lo <= t <= hi]
    if len(inside) < 2:
        return None
    return max(b - a for a, b in zip(inside, inside[1:]))


def bench_flood(quick: bool = False, n: int | None = None, scenario: str | None = None, start: int = START,
                congestion: str = "block") -> dict:
    from schemas import keys
    from schemas.messages import MotionCommand, ServiceStatus
    from services.launch import registry
    from services.launch.config import scenario_params
    from services.launch.supervisor import Supervisor, qnav_cmd
    from services.runtime.bus import ZenohBus
    from sim.scenario import SCENARIO_DIR, load_scenario

    n = n or (10_000 if quick else FLOOD_MESSAGES)
    path = scenario or os.path.join(SCENARIO_DIR, SCENARIO)
    scn = load_scenario(path)
    params = scenario_params(scn)
    tmp = tempfile.mkdtemp(prefix="qnav-flood-")
    record = os.path.join(tmp, "trial.json")
    sup = Supervisor(log_dir=os.path.join(tmp, "logs"))
    bus = None
    cmd_stamps: list[float] = []
    status: dict[str, ServiceStatus] = {}
    lock = threading.Lock()
    floods: list[dict] = []
    uss0: dict[str, float] = {}
    uss_peak: dict[str, float] = {}
    try:
        ep = sup.start_router()
        for s in registry.DEFAULT_SERVICES:
            sup.start(s, qnav_cmd("service", s, "--connect", ep, "--clock", "realtime",
                                  "--params-json", json.dumps(params.get(s, {}))))
        bus = ZenohBus(connect=[ep])
        alive: set[str] = set()
        bus.watch_alive("qnav/r1/alive/*", lambda k, up: (alive.add if up else alive.discard)(k))

        def on_cmd(k, p, a):
            m = MotionCommand.model_validate_json(p)
            with lock:
                cmd_stamps.append(m.stamp)

        def on_status(k, p, a):
            try:
                st = ServiceStatus.model_validate_json(p)
            except ValueError:
                return
            with lock:
                status[st.service] = st

        bus.subscribe(keys.key("r1", "pilot", "cmd_vel"), on_cmd)
        bus.subscribe("qnav/r1/*/status", on_status)
        want = {keys.alive_key("r1", s) for s in registry.DEFAULT_SERVICES}
        end = time.monotonic() + 90
        while not want <= alive and time.monotonic() < end:
            time.sleep(0.05)
        if not want <= alive:
            raise RuntimeError(f"services not alive: {sorted(want - alive)}")
        sup.start("sim", qnav_cmd("sim", path, "--start", str(start), "--seed", "0", "--connect", ep, "--clock",
                                  "realtime", "--max-time", str(MAX_TIME_S), "--record", record))
        end = time.monotonic() + 60
        while time.monotonic() < end:
            with lock:
                if len(cmd_stamps) >= 5:
                    break
            time.sleep(0.05)
        time.sleep(WARMUP_S)
        pids = {name: c.proc.pid for name, c in sup.children.items()}
        for name, pid in pids.items():
            v = uss_mb(pid)
            if v is not None:
                uss0[name] = uss_peak[name] = v
        stop_sampling = threading.Event()

        def sample() -> None:
            while not stop_sampling.wait(0.1):
                for name, pid in pids.items():
                    v = uss_mb(pid)
                    if v is not None and name in uss_peak:
                        uss_peak[name] = max(uss_peak[name], v)

        sampler = threading.Thread(target=sample, daemon=True)
        sampler.start()
        for i, key in enumerate(KEYS):
            if "sim" in sup.poll():
                break
            t_begin = time.time()
            out = subprocess.run([sys.executable, "-m", "services.lab.bench_flood", "flood", ep, key, str(n),
                                  congestion],
                                 capture_output=True, text=True, timeout=300)
            t_end = time.time()
            if out.returncode != 0:
                raise RuntimeError(f"the flooder failed: {out.stderr.strip()[-500:]}")
            sent = json.loads(out.stdout.strip().splitlines()[-1])
            floods.append({"key": key, "begin": t_begin, "end": t_end, **sent})
            time.sleep(AFTER_S if i == len(KEYS) - 1 else BETWEEN_S)
        end = time.monotonic() + MAX_TIME_S
        while "sim" not in sup.poll() and time.monotonic() < end:
            time.sleep(0.2)
        stop_sampling.set()
        sampler.join(1.0)
        time.sleep(1.2)  # one more status from everyone
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()
    rec = {}
    if os.path.exists(record):
        with open(record) as f:
            rec = json.load(f)
    out: dict = {"flood_messages": n, "congestion": congestion, "scenario": scn.name, "start": start}
    with lock:
        stamps = sorted(cmd_stamps)
        st = dict(status)
    windows = []
    for f in floods:
        name = f["key"].split("/", 2)[2].replace("/", "_")
        lo, hi = f["begin"] - 1.0, f["end"] + AFTER_S
        windows.append((lo, hi))
        out[f"{name}_send_s"] = f["send_s"]
        gap = _max_gap(stamps, lo, hi)
        out[f"{name}_max_cmd_gap_s"] = None if gap is None else round(gap, 3)
    quiet = [b - a for a, b in zip(stamps, stamps[1:]) if not any(lo <= a <= hi for lo, hi in windows)]
    out["quiet_max_cmd_gap_s"] = round(max(quiet), 3) if quiet else None
    growth = {k: round(uss_peak[k] - uss0[k], 1) for k in uss0}
    services_growth = {k: v for k, v in growth.items() if k in registry.DEFAULT_SERVICES}
    out["uss_growth_mb_max"] = max(services_growth.values()) if services_growth else None
    out["uss_growth_mb"] = growth
    out["uss_before_mb"] = {k: round(v, 1) for k, v in uss0.items()}
    out["dropped"] = {s: dict(sorted(v.rejects_by_reason.items())) for s, v in sorted(st.items()) if v.rejects}
    out["reached"] = rec.get("reached")
    out["failure"] = rec.get("failure")
    out["sim_time_s"] = rec.get("sim_time_s")
    if not math.isfinite(out["sim_time_s"] or 0.0):
        out["sim_time_s"] = None
    return out


if __name__ == "__main__":
    if len(sys.argv) in (5, 6) and sys.argv[1] == "flood":
        sys.exit(_flooder(sys.argv[2], sys.argv[3], int(sys.argv[4]), *sys.argv[5:]))
    raise SystemExit("usage: python -m services.lab.bench_flood flood ENDPOINT KEY N [block|drop]")
