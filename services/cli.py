"""The ``qnav`` command line."""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys


def _setup_logging(verbose: int) -> None:
    level = os.environ.get("QNAV_LOG", "").upper() or ("DEBUG" if verbose > 1 else "INFO" if verbose else "WARNING")
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)


def _load_params(path: str | None) -> dict:
    if not path:
        return {}
    import yaml

    try:
        with open(path) as f:
            data = yaml.safe_load(f) or {}
    except OSError as e:
        raise SystemExit(f"{path}: cannot read parameters: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise SystemExit(f"{path}: not valid YAML: {e}") from None
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise SystemExit(f"{path}: parameters must be a mapping of service name to a mapping of values")
    return data


def cmd_run(a) -> int:
    from sim.scenario import ScenarioError, load_scenario
    from sim.trial import run_trial

    try:
        scenario = load_scenario(a.scenario)
    except ScenarioError as e:
        print(e, file=sys.stderr)
        return 2
    log_dir = os.path.join(a.out, "logs") if a.out else None
    rec = run_trial(scenario, start=a.start, seed=a.seed, mode=a.mode, max_time=a.max_time,
                    params=_load_params(a.params), log_dir=log_dir)
    if a.out:
        os.makedirs(a.out, exist_ok=True)
        with open(os.path.join(a.out, "trial.json"), "w") as f:
            json.dump(rec, f, indent=2)
    if a.json:
        print(json.dumps(rec))
    else:
        outcome = "reached the target" if rec["reached"] else f"failed ({rec['failure']})"
        print(f"{rec['scenario']} start {rec['start']} seed {rec['seed']} [{rec['mode']}]: {outcome} in "
              f"{rec['sim_time_s']:.1f} s simulated ({rec['wall_time_s']:.1f} s wall), path {rec['path_length_m']:.2f} m, "
              f"final distance {rec['final_distance_m']:.2f} m, collisions {rec['collisions']}")
        print(f"winning bids: {json.dumps(rec['winning_bids'])}")
    return 0 if rec["reached"] else 1


def cmd_service(a) -> int:
    from services import registry
    from services.runtime.bus import ZenohBus
    from services.runtime.host import Host
    from services.runtime.node import Node

    params = _load_params(a.params).get(a.name, {})
    if a.params_json:
        params.update(json.loads(a.params_json))
    cls = registry.load(a.name)
    try:
        svc = cls(params)
    except Exception as e:  # pydantic ValidationError: name the parameter
        raise SystemExit(f"{a.name}: bad parameters: {e}") from None
    bus = ZenohBus(connect=a.connect, mode=a.zenoh_mode, config_file=a.zenoh_config)
    node = Node(svc, bus, robot=a.robot, seed=a.seed, clock=a.clock, dt=a.dt, instance=a.instance)
    Host(bus, [node]).run()
    return 0


def cmd_sim(a) -> int:
    from sim.scenario import ScenarioError, load_scenario
    from sim.trial import run_sim_process

    try:
        scenario = load_scenario(a.scenario)
    except ScenarioError as e:
        print(e, file=sys.stderr)
        return 2
    rec = run_sim_process(scenario, a.start, a.seed, a.connect, clock=a.clock, max_time=a.max_time,
                          params=_load_params(a.params), record_path=a.record)
    print(json.dumps(rec), flush=True)
    return 0 if rec["reached"] else 1


def cmd_up(a) -> int:
    from services import registry
    from sim.scenario import ScenarioError, load_scenario
    from sim.trial import free_port, scenario_params, merge_params, wait_port
    from services.supervisor import Supervisor, qnav_cmd
    import time

    try:
        scenario = load_scenario(a.scenario)
    except ScenarioError as e:
        print(e, file=sys.stderr)
        return 2
    port = a.port or free_port()
    ep = f"tcp/127.0.0.1:{port}"
    params = merge_params(scenario_params(scenario), _load_params(a.params))
    log_dir = os.path.join(a.out, "logs") if a.out else None
    sup = Supervisor(log_dir=log_dir)
    record = os.path.join(a.out, "trial.json") if a.out else None
    if a.out:
        os.makedirs(a.out, exist_ok=True)
    rc = 1
    try:
        sup.start("router", qnav_cmd("router", "--listen", ep))
        wait_port(port)
        for s in registry.DEFAULT_SERVICES:
            sup.start(s, qnav_cmd("service", s, "--connect", ep, "--clock", "realtime", "--seed", str(a.seed),
                                  "--params-json", json.dumps(params.get(s, {}))))
        sim_cmd = qnav_cmd("sim", a.scenario, "--start", str(a.start), "--seed", str(a.seed), "--connect", ep,
                           "--clock", "realtime", "--max-time", str(a.max_time))
        if a.params:
            sim_cmd += ["--params", a.params]
        if record:
            sim_cmd += ["--record", record]
        sup.start("sim", sim_cmd)
        print(f"qnav up: router on {ep}; {len(registry.DEFAULT_SERVICES)} services and the simulator started"
              f"{' (logs in ' + log_dir + ')' if log_dir else ''}; Ctrl-C stops everything", file=sys.stderr)
        while True:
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
        sup.stop_all()
    if record and os.path.exists(record):
        with open(record) as f:
            rec = json.load(f)
        outcome = "reached the target" if rec["reached"] else f"failed ({rec['failure']})"
        print(f"{rec['scenario']} start {rec['start']}: {outcome} in {rec['sim_time_s']:.1f} s")
    return rc


def cmd_router(a) -> int:
    import signal
    import threading

    from services.runtime.bus import zenoh_config

    import zenoh

    zenoh.init_log_from_env_or("error")
    session = zenoh.open(zenoh_config("router", connect=a.connect, listen=a.listen, config_file=a.zenoh_config))
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        print(f"qnav router listening on {', '.join(a.listen)}", file=sys.stderr, flush=True)
        while not stop.wait(0.5):
            pass
    finally:
        session.close()
    return 0


def cmd_schemas(a) -> int:
    from schemas.export import export

    paths = export(a.dir)
    print(f"wrote {len(paths)} schemas to {a.dir}")
    return 0


def cmd_bench(a) -> int:
    from services.bench import run_benches

    results = run_benches(a.names or None, quick=a.quick)
    if a.json:
        print(json.dumps(results))
    else:
        for name, figs in results.items():
            print(f"[{name}]")
            for k, v in figs.items():
                print(f"  {k}: {v}")
    return 0


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="qnav", description="qualitative landmark-based robot navigation")
    p.add_argument("-v", "--verbose", action="count", default=0)
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="run one trial to its end")
    r.add_argument("scenario")
    r.add_argument("--start", type=int, default=0)
    r.add_argument("--seed", type=int, default=0)
    r.add_argument("--mode", choices=("inproc", "zenoh"), default="inproc")
    r.add_argument("--max-time", type=float, default=120.0, help="simulated seconds before the trial fails")
    r.add_argument("--out", help="directory for the trial record and service logs")
    r.add_argument("--params", help="YAML file of parameters: {service: {name: value}}")
    r.add_argument("--json", action="store_true", help="print the trial record as JSON on the last line")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("service", help="run one service as its own process over Zenoh")
    s.add_argument("name")
    s.add_argument("--robot", default="r1")
    s.add_argument("--instance", help="instance name (default: the service's name)")
    s.add_argument("--connect", action="append", default=None, help="zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    s.add_argument("--zenoh-mode", default="client", choices=("client", "peer"))
    s.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file")
    s.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--dt", type=float, default=0.05)
    s.add_argument("--params", help="YAML file of parameters: {service: {name: value}}")
    s.add_argument("--params-json", help="this service's parameters as a JSON object")
    s.set_defaults(func=cmd_service)

    sm = sub.add_parser("sim", help="run the simulated robot as its own process over Zenoh")
    sm.add_argument("scenario")
    sm.add_argument("--start", type=int, default=0)
    sm.add_argument("--seed", type=int, default=0)
    sm.add_argument("--connect", action="append", default=None)
    sm.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    sm.add_argument("--max-time", type=float, default=300.0)
    sm.add_argument("--params")
    sm.add_argument("--record", help="write the trial record here")
    sm.set_defaults(func=cmd_sim)

    up = sub.add_parser("up", help="start router, simulator and every service as processes, in real time")
    up.add_argument("scenario")
    up.add_argument("--start", type=int, default=0)
    up.add_argument("--seed", type=int, default=0)
    up.add_argument("--port", type=int, help="router port (default: a free one)")
    up.add_argument("--max-time", type=float, default=300.0)
    up.add_argument("--params")
    up.add_argument("--out", help="directory for logs and the trial record")
    up.set_defaults(func=cmd_up)

    ro = sub.add_parser("router", help="run an embedded zenoh router")
    ro.add_argument("--listen", action="append", default=None)
    ro.add_argument("--connect", action="append", default=None, help="another router to link to")
    ro.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file")
    ro.set_defaults(func=cmd_router)

    b = sub.add_parser("bench", help="run benchmarks and print measured figures")
    b.add_argument("names", nargs="*")
    b.add_argument("--quick", action="store_true", help="fewer samples")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)

    sc = sub.add_parser("schemas", help="wire contract tools")
    scs = sc.add_subparsers(dest="sub", required=True)
    ex = scs.add_parser("export", help="write JSON Schema for every message")
    ex.add_argument("dir")
    ex.set_defaults(func=cmd_schemas)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _setup_logging(args.verbose)
    if getattr(args, "cmd", None) == "router" and not args.listen:
        args.listen = ["tcp/127.0.0.1:7447"]
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
