"""``qnav up``: a router, the simulator and every service as OS processes,
in real time, until the trial ends, a service dies or the user stops it;
``qnav swap`` requests are served while it runs."""
from __future__ import annotations

import json
import os
import sys
import time

from services.launch import registry
from services.launch.config import load_params_file, merge_params, scenario_params
from services.launch.router import UNAUTHENTICATED
from services.launch.supervisor import Supervisor, free_port, qnav_cmd
from services.runtime.bus import BusOptions
from sim.scenario import load_scenario


def up(scenario_path: str, *, start: int = 0, seed: int = 0, port: int | None = None, max_time: float = 300.0,
       params_path: str | None = None, out: str | None = None) -> tuple[int, dict | None]:
    """Run the stack; the exit status (the simulator's, 130 on Ctrl-C, 1 when a
    service exits) and the trial record when ``out`` was given."""
    from services.launch.swap import SwapHandler

    scenario = load_scenario(scenario_path)
    port = port or free_port()
    ep = f"tcp/127.0.0.1:{port}"
    params = merge_params(scenario_params(scenario), load_params_file(params_path))
    log_dir = os.path.join(out, "logs") if out else None
    sup = Supervisor(log_dir=log_dir)
    record = os.path.join(out, "trial.json") if out else None
    if out:
        os.makedirs(out, exist_ok=True)
    rc = 1
    bus = None
    try:
        sup.start_router(port)
        for s in registry.DEFAULT_SERVICES:
            sup.start(s, qnav_cmd("service", s, "--connect", ep, "--clock", "realtime", "--seed", str(seed),
                                  "--params-json", json.dumps(params.get(s, {}))))
        sim_cmd = qnav_cmd("sim", scenario_path, "--start", str(start), "--seed", str(seed), "--connect", ep,
                           "--clock", "realtime", "--max-time", str(max_time))
        if params_path:
            sim_cmd += ["--params", params_path]
        if record:
            sim_cmd += ["--record", record]
        sup.start("sim", sim_cmd)
        bus = BusOptions(connect=(ep,)).open("qnav up")
        swapper = SwapHandler(bus, sup)
        print(f"qnav up: router on {ep}; {len(registry.DEFAULT_SERVICES)} services and the simulator started"
              f"{' (logs in ' + log_dir + ')' if log_dir else ''}; `qnav swap NAME --connect {ep}` replaces one;"
              f" Ctrl-C stops everything", file=sys.stderr, flush=True)
        print(UNAUTHENTICATED.format(what="qnav up", where=ep), file=sys.stderr, flush=True)
        while True:
            swapper.poll()
            exited = sup.poll()
            if "sim" in exited:
                rc = exited["sim"]
                break
            crashed = {n: c for n, c in exited.items() if n != "sim"}
            if crashed:
                print(f"qnav up: {crashed} exited", file=sys.stderr)
                break
            time.sleep(0.1)
    except KeyboardInterrupt:
        rc = 130
    finally:
        if bus is not None:
            bus.close()
        sup.stop_all()
    rec = None
    if record and os.path.exists(record):
        with open(record) as f:
            rec = json.load(f)
    return rc, rec
