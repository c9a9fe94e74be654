"""``qnav bench swap``: how long ``qnav swap`` takes on the stack of ``qnav
up`` (a router, every service and the simulator on ``class3_landmarks`` as
real-time processes), with and without the supervisor's warm spare.

For each setting the Target Tracker is swapped ``n`` times while the robot
drives.  Figures, seconds (medians, with the largest):

* ``request_to_serving``: from the swap query leaving the asker to its
  answer, which comes once the new process has said it is ``active``
  (subscribed, started, alive, serving; then the old one drains);
* ``cli_wall``: one whole ``qnav swap target_tracker`` command, its own
  interpreter's start included (with the spare only);
* ``load_average_1min``: the machine's load when it ended (the figures
  depend on it: every start competes with the running stack for the CPUs).
"""
from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import threading
import time


def bench_swap(quick: bool = False) -> dict:
    from services.launch import registry
    from services.launch.config import merge_params, scenario_params
    from services.launch.supervisor import Supervisor, qnav_cmd
    from services.launch.swap import SwapHandler, request_swap
    from services.runtime.bus import ZenohBus
    from sim.scenario import load_scenario

    path = os.path.join(os.path.dirname(__file__), "..", "..", "sim", "scenarios", "class3_landmarks.yaml")
    path = os.path.normpath(path)
    params = merge_params(scenario_params(load_scenario(path)), {})
    n = 3 if quick else 5
    out: dict = {"swaps_per_setting": n}
    for spare in (False, True):
        sup = Supervisor(spare=spare)
        bus = asker = None
        try:
            ep = sup.start_router()
            for s in registry.DEFAULT_SERVICES:
                sup.start(s, qnav_cmd("service", s, "--connect", ep, "--clock", "realtime",
                                      "--params-json", json.dumps(params.get(s, {}))))
            sup.start("sim", qnav_cmd("sim", path, "--connect", ep, "--clock", "realtime", "--max-time", "600"))
            bus = ZenohBus(connect=[ep])
            handler = SwapHandler(bus, sup)
            asker = ZenohBus(connect=[ep])
            times, errors, cli = [], [], []
            results: list = []
            done = threading.Event()

            def ready(k: int) -> None:
                """The stack started (5 s), then each time: the spare has done its imports (else 3 s)."""
                end = time.monotonic() + (5.0 if k == 0 else 3.0)
                while time.monotonic() < end or (spare and not sup.spare_ready()):
                    handler.poll()
                    sup.tend()
                    time.sleep(0.01)

            def ask() -> None:
                t0 = time.monotonic()
                rep = request_swap(asker, "target_tracker", timeout=30)
                results.append((time.monotonic() - t0, rep))
                done.set()

            for k in range(n + (1 if spare else 0)):
                done.clear()
                ready(k)
                th = threading.Thread(target=ask, daemon=True) if k < n else None
                if th is None:  # the whole command, as a user types it
                    t0 = time.monotonic()
                    cmd = subprocess.Popen(qnav_cmd("swap", "target_tracker", "--connect", ep),
                                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                    while cmd.poll() is None:
                        handler.poll()
                        sup.tend()
                        time.sleep(0.01)
                    cli.append(time.monotonic() - t0)
                    if cmd.returncode != 0:
                        errors.append(cmd.stderr.strip())
                    continue
                th.start()
                while not done.is_set():
                    handler.poll()  # answers, then stops the old process
                    sup.tend()
                    time.sleep(0.01)
                th.join()
                dt, rep = results[-1]
                if rep is None or not rep.ok:
                    errors.append(rep.error if rep is not None else "no answer")
                    continue
                times.append(dt)
            key = "spare" if spare else "cold"
            out[key] = {
                "request_to_serving_s_median": round(statistics.median(times), 3) if times else None,
                "request_to_serving_s_max": round(max(times), 3) if times else None,
                "errors": errors,
            }
            if cli:
                out[key]["cli_wall_s"] = round(cli[0], 3)
        finally:
            for b in (bus, asker):
                if b is not None:
                    b.close()
            sup.stop_all()
    out["load_average_1min"] = round(os.getloadavg()[0], 2)
    return out


if __name__ == "__main__":
    print(json.dumps(bench_swap("--quick" in sys.argv)))
