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


def _file_and_env_params(path: str | None) -> dict:
    """Parameters of every trial service from a file, overridden by QNAV_<SERVICE>_<PARAM> variables."""
    from services import registry
    from services.params import ParamError, env_params

    params = _load_params(path)
    for s in registry.DEFAULT_SERVICES:
        if any(k.startswith(f"QNAV_{s.upper()}_") for k in os.environ):
            try:
                params.setdefault(s, {}).update(env_params(s, registry.load(s).Params))
            except ParamError as e:
                raise SystemExit(str(e)) from None
    return params


def _scenario(path: str):
    """The scenario file, or its error (file, key path, reason) and exit status 2."""
    from sim.scenario import ScenarioError, load_scenario

    try:
        return load_scenario(path)
    except ScenarioError as e:
        print(e, file=sys.stderr)
        raise SystemExit(2) from None


def cmd_run(a) -> int:
    from sim.trial import run_trial

    scenario = _scenario(a.scenario)
    log_dir = os.path.join(a.out, "logs") if a.out else None
    rec = run_trial(scenario, start=a.start, seed=a.seed, mode=a.mode, max_time=a.max_time,
                    params=_file_and_env_params(a.params), log_dir=log_dir)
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
    from services.runtime.host import Host
    from services.runtime.node import Node

    cls = registry.load(a.name)
    svc = _build_service(cls, a.name, a)
    bus = _open_bus(a, identity=a.name)
    try:
        node = Node(svc, bus, robot=a.robot, seed=a.seed, clock=a.clock, dt=a.dt, instance=a.instance)
    except ValueError as e:
        bus.close()
        raise SystemExit(f"qnav service {a.name}: {e}") from None
    ok = Host(bus, [node]).run()  # closes the bus on every path
    # a real-time service ends when it is stopped; a lockstep one when the run ends
    return 0 if ok or a.clock == "realtime" else 1


def _start_params(cls, name: str, a) -> dict:
    """A service's start parameters: defaults < file (--params, --params-json) < QNAV_<SERVICE>_<PARAM> < --set."""
    from services.params import ParamError, merge_start_params

    params = {}
    if getattr(a, "scenario", None):  # what a user tells the robot of a scenario: its target, large labels
        from sim.scenario import ScenarioError, load_scenario
        from sim.trial import scenario_params

        try:
            params.update(scenario_params(load_scenario(a.scenario)).get(name, {}))
        except ScenarioError as e:
            raise SystemExit(str(e)) from None
    params.update(_load_params(a.params).get(name, {}))
    if getattr(a, "params_json", None):
        try:
            extra = json.loads(a.params_json)
        except json.JSONDecodeError as e:
            raise SystemExit(f"{name}: --params-json is not valid JSON: {e}") from None
        if not isinstance(extra, dict):
            raise SystemExit(f"{name}: --params-json must be a JSON object")
        params.update(extra)
    try:
        return merge_start_params(name, cls.Params, file=params, flags=a.set)
    except ParamError as e:
        raise SystemExit(str(e)) from None


def _open_bus(a, identity: str | None = None):
    """A Zenoh session for a command, or a one-line error (no traceback) when no router answers.
    ``identity``: the TLS certificate name when --tls-name is not given (else $QNAV_TLS_NAME)."""
    from services.runtime.bus import ZenohBus

    try:
        return ZenohBus(connect=a.connect, mode=a.zenoh_mode, config_file=a.zenoh_config,
                        tls_dir=getattr(a, "tls_dir", None), identity=getattr(a, "tls_name", None) or identity)
    except ValueError as e:  # a bad setting (config file, TLS directory or identity)
        raise SystemExit(f"qnav {a.cmd}: {e}") from None
    except Exception as e:
        raise SystemExit(f"qnav {a.cmd}: cannot open a Zenoh session ({', '.join(a.connect or ['default'])}): "
                         f"{str(e).split(' at ')[0]}") from None


def _add_tls_args(p, default_name: str | None) -> None:
    """--tls-dir and --tls-name: mutual TLS with a certificate of deploy/make-certs.sh."""
    p.add_argument("--tls-dir", help="directory of deploy/make-certs.sh (ca.pem, NAME/cert.pem, NAME/key.pem): "
                                     "connect with mutual TLS (default: $QNAV_TLS_DIR)")
    p.add_argument("--tls-name", help="the certificate (identity) to present"
                                      + (f" (default: {default_name})" if default_name else
                                         " (default: $QNAV_TLS_NAME)"))


def _build_service(cls, name: str, a):
    from services.params import ParamError, build

    try:
        return build(cls, name, _start_params(cls, name, a))
    except ParamError as e:
        raise SystemExit(str(e)) from None


def cmd_param(a) -> int:
    """Get or set a parameter of a running service over the bus (exit 1: refused, 3: no answer)."""
    import queue
    import threading
    import time

    from schemas import keys
    from schemas.messages import ParamReply, ParamRequest

    if a.op == "set" and a.value is None:
        print("qnav param set SERVICE NAME VALUE: a value is needed", file=sys.stderr)
        return 2
    if a.op == "get" and a.value is not None:
        print("qnav param get SERVICE NAME takes no value", file=sys.stderr)
        return 2
    try:
        keys.check_chunk(a.service, "service name")
        keys.check_chunk(a.robot, "robot name")
    except ValueError as e:
        print(e, file=sys.stderr)
        return 2
    me = f"param-{os.getpid()}"
    bus = _open_bus(a, identity=os.environ.get("QNAV_TLS_NAME") or "operator")
    try:
        replies: queue.Queue = queue.Queue()
        alive = threading.Event()
        bus.subscribe(keys.key(a.robot, a.service, "param_reply"), lambda k, p, at: replies.put(p))
        bus.watch_alive(keys.alive_key(a.robot, a.service), lambda k, up: alive.set() if up else alive.clear())
        deadline = time.monotonic() + a.timeout
        if not alive.wait(max(0.0, deadline - time.monotonic())):
            print(f"qnav param: no service {a.service!r} is alive on robot {a.robot!r} "
                  f"(waited {a.timeout:g} s)", file=sys.stderr)
            return 3
        seq = 0
        while time.monotonic() < deadline:
            req = ParamRequest(stamp=time.time(), sender=me, seq=seq, op=a.op, service=a.service, name=a.name,
                               value=a.value)
            bus.publish(keys.key(a.robot, me, "param"), req.model_dump_json().encode())
            resend = min(deadline, time.monotonic() + 1.0)
            while time.monotonic() < resend:
                try:
                    raw = replies.get(timeout=max(0.01, resend - time.monotonic()))
                except queue.Empty:
                    continue
                try:
                    rep = ParamReply.model_validate_json(raw)
                except ValueError:
                    continue
                if rep.requester != me or rep.name != a.name:
                    continue
                if a.json:
                    print(rep.model_dump_json())
                elif not rep.ok:
                    print(f"qnav param: refused: {rep.error}", file=sys.stderr)
                elif a.name == "*" and isinstance(rep.value, str):
                    print(json.dumps(json.loads(rep.value), indent=2, sort_keys=True))
                elif a.op == "set":
                    print(f"{a.service}.{a.name} = {json.dumps(rep.value) if not isinstance(rep.value, str) else rep.value}")
                else:
                    print(rep.value if isinstance(rep.value, str) else json.dumps(rep.value))
                return 0 if rep.ok else 1
            seq += 1
        print(f"qnav param: {a.service!r} on robot {a.robot!r} did not answer within {a.timeout:g} s", file=sys.stderr)
        return 3
    finally:
        bus.close()


def cmd_teleop(a) -> int:
    """Teleoperation from stdin: one command a line (see services/teleop)."""
    import threading

    from services.runtime.host import Host
    from services.runtime.node import Node
    from services.teleop import HELP, Teleop

    svc = _build_service(Teleop, "teleop", a)
    bus = _open_bus(a, identity=a.instance or "teleop")
    node = Node(svc, bus, robot=a.robot, clock="realtime", instance=a.instance)
    host = Host(bus, [node])
    svc.on_quit = host.request_stop
    quiet = a.quiet or not sys.stdin.isatty()

    def read_stdin() -> None:
        if not quiet:
            print(f"qnav teleop on robot {a.robot}: {HELP}", file=sys.stderr, flush=True)
        for line in sys.stdin:
            try:
                cmd = svc.submit(line)
            except ValueError as e:
                print(f"teleop: {e}", file=sys.stderr, flush=True)
                continue
            if cmd is not None and not quiet:
                print(f"teleop: {cmd[0]}{f' {cmd[1]:g} deg' if cmd[0] == 'move' else ''}", file=sys.stderr, flush=True)
            if cmd is not None and cmd[0] == "quit":
                return
        svc.submit("quit")  # end of input: release and end

    threading.Thread(target=read_stdin, name="teleop-stdin", daemon=True).start()
    host.run()
    return 0


def cmd_sim(a) -> int:
    from sim.trial import run_sim_process

    scenario = _scenario(a.scenario)
    rec = run_sim_process(scenario, a.start, a.seed, a.connect, clock=a.clock, max_time=a.max_time,
                          params=_load_params(a.params), record_path=a.record)
    print(json.dumps(rec), flush=True)
    return 0 if rec["reached"] else 1


def cmd_up(a) -> int:
    from services import registry
    from services.supervisor import free_port
    from sim.trial import scenario_params, merge_params
    from services.supervisor import Supervisor, qnav_cmd
    import time

    scenario = _scenario(a.scenario)
    port = a.port or free_port()
    ep = f"tcp/127.0.0.1:{port}"
    params = merge_params(scenario_params(scenario), _load_params(a.params))
    log_dir = os.path.join(a.out, "logs") if a.out else None
    sup = Supervisor(log_dir=log_dir)
    record = os.path.join(a.out, "trial.json") if a.out else None
    if a.out:
        os.makedirs(a.out, exist_ok=True)
    rc = 1
    bus = None
    try:
        sup.start_router(port)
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
        from services.runtime.bus import ZenohBus
        from services.swap import SwapHandler

        bus = ZenohBus(connect=[ep])
        swapper = SwapHandler(bus, sup)
        print(f"qnav up: router on {ep}; {len(registry.DEFAULT_SERVICES)} services and the simulator started"
              f"{' (logs in ' + log_dir + ')' if log_dir else ''}; `qnav swap NAME --connect {ep}` replaces one;"
              f" Ctrl-C stops everything", file=sys.stderr)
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
    if record and os.path.exists(record):
        with open(record) as f:
            rec = json.load(f)
        outcome = "reached the target" if rec["reached"] else f"failed ({rec['failure']})"
        print(f"{rec['scenario']} start {rec['start']}: {outcome} in {rec['sim_time_s']:.1f} s")
    return rc


def cmd_swap(a) -> int:
    from services.swap import request_swap

    bus = _open_bus(a, identity=os.environ.get("QNAV_TLS_NAME") or "operator")
    try:
        rep = request_swap(bus, a.name, robot=a.robot, timeout=a.timeout)
    finally:
        bus.close()
    if rep is None:
        print(f"qnav swap: no supervisor answered (is `qnav up` running on {', '.join(a.connect or ['the default'])}?)",
              file=sys.stderr)
        return 3
    if not rep.ok:
        print(f"qnav swap {a.name}: {rep.error}", file=sys.stderr)
        return 1
    print(f"{a.name}: pid {rep.old_pid} replaced by pid {rep.new_pid}")
    return 0


def cmd_router(a) -> int:
    import signal
    import threading

    from services.runtime.bus import zenoh_config

    import zenoh

    zenoh.init_log_from_env_or("error")
    try:
        conf = zenoh_config("router", connect=a.connect, listen=a.listen, config_file=a.zenoh_config,
                            tls_dir=a.tls_dir, identity=a.tls_name, acl=a.acl, trust=a.trust)
    except ValueError as e:
        raise SystemExit(f"qnav router: {e}") from None
    if a.print_config:
        print(json.dumps({k: json.loads(conf.get_json(k)) for k in
                          ("mode", "listen", "connect", "scouting", "transport", "access_control")}, indent=2))
        return 0
    listen = json.loads(conf.get_json("listen/endpoints"))
    listen = listen if isinstance(listen, list) else listen.get("router", [])
    tls_on = json.loads(conf.get_json("transport/link/tls/enable_mtls")) is True
    if json.loads(conf.get_json("access_control/enabled")) is True and not tls_on:
        raise SystemExit("qnav router: access control needs mutual TLS (--tls-dir, $QNAV_TLS_DIR or the config "
                         "file's transport.link.tls): it knows who publishes by their certificate")
    if tls_on:
        plain = [e for e in listen if not str(e).startswith("tls/")]
        if plain:
            print(f"qnav router: warning: mutual TLS is set up but {', '.join(plain)} accepts unauthenticated, "
                  "unencrypted links", file=sys.stderr, flush=True)
    try:
        session = zenoh.open(conf)
    except Exception as e:
        raise SystemExit(f"qnav router: cannot start on {', '.join(map(str, listen)) or 'no endpoint'}: "
                         f"{str(e).split(' at ')[0]}") from None
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    try:
        acl_on = json.loads(conf.get_json("access_control/enabled")) is True
        print(f"qnav router listening on {', '.join(map(str, listen))}"
              f"{' (mutual TLS)' if tls_on else ''}{' (access control)' if acl_on else ''}", file=sys.stderr, flush=True)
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
    r.add_argument("--max-time", type=float, default=300.0, help="simulated seconds before the trial fails")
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
    s.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file (default: $QNAV_ZENOH_CONFIG)")
    _add_tls_args(s, "the service's name")
    s.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--dt", type=float, default=0.05)
    s.add_argument("--params", help="YAML file of parameters: {service: {name: value}}")
    s.add_argument("--params-json", help="this service's parameters as a JSON object")
    s.add_argument("--scenario", help="take the target and the label sizes from this scenario file")
    s.add_argument("--set", action="append", default=None, metavar="NAME=VALUE",
                   help="set a parameter (repeatable; VALUE is JSON when it parses; NAME.KEY sets one entry); "
                        "precedence: defaults < --params/--params-json < QNAV_<SERVICE>_<PARAM> < --set")
    s.set_defaults(func=cmd_service)

    pa = sub.add_parser("param", help="get or set a parameter of a running service over the bus")
    pa.add_argument("op", choices=("get", "set"))
    pa.add_argument("service", help="the service (instance) name, e.g. coordinator")
    pa.add_argument("name", help="parameter name, NAME.KEY for one entry of a mapping, '*' for all (get)")
    pa.add_argument("value", nargs="?", help="for set: the new value (JSON when it parses, else a string)")
    pa.add_argument("--robot", default="r1")
    pa.add_argument("--connect", action="append", default=None, help="zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    pa.add_argument("--zenoh-mode", default="client", choices=("client", "peer"))
    pa.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file (default: $QNAV_ZENOH_CONFIG)")
    _add_tls_args(pa, "$QNAV_TLS_NAME, else operator")
    pa.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the service's answer")
    pa.add_argument("--json", action="store_true", help="print the whole reply as JSON")
    pa.set_defaults(func=cmd_param)

    te = sub.add_parser("teleop", help="teleoperation: bid 1.0 for motion from commands on stdin")
    te.add_argument("--robot", default="r1")
    te.add_argument("--instance", help="bidder name (default: teleop; it must be one of the Coordinator's caps)")
    te.add_argument("--connect", action="append", default=None, help="zenoh endpoint, e.g. tcp/127.0.0.1:7447")
    te.add_argument("--zenoh-mode", default="client", choices=("client", "peer"))
    te.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file (default: $QNAV_ZENOH_CONFIG)")
    _add_tls_args(te, "the instance name, else teleop")
    te.add_argument("--params", help="YAML file of parameters: {service: {name: value}}")
    te.add_argument("--set", action="append", default=None, metavar="NAME=VALUE", help="set a parameter (repeatable)")
    te.add_argument("--quiet", action="store_true", help="no prompt or echo on stderr")
    te.set_defaults(func=cmd_teleop)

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

    sw = sub.add_parser("swap", help="replace a service's process in a running `qnav up` (new one first)")
    sw.add_argument("name")
    sw.add_argument("--connect", action="append", default=None)
    sw.add_argument("--robot", default="r1")
    sw.add_argument("--timeout", type=float, default=30.0)
    sw.add_argument("--zenoh-mode", default="client", choices=("client", "peer"))
    sw.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file (default: $QNAV_ZENOH_CONFIG)")
    _add_tls_args(sw, "$QNAV_TLS_NAME, else operator")
    sw.set_defaults(func=cmd_swap)

    ro = sub.add_parser("router", help="run an embedded zenoh router")
    ro.add_argument("--listen", action="append", default=None)
    ro.add_argument("--connect", action="append", default=None, help="another router to link to")
    ro.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file (default: $QNAV_ZENOH_CONFIG); "
                                          "the other options override it")
    _add_tls_args(ro, None)
    ro.add_argument("--acl", action="store_true",
                    help="access control: only the Coordinator's (pilot's, vision's) certificate may publish its "
                         "commands; needs --tls-dir (see services/security.py)")
    ro.add_argument("--trust", action="append", default=None, metavar="NAME",
                    help="with --acl: accept commands forwarded by this identity (the off-board router trusts "
                         "robot-router)")
    ro.add_argument("--print-config", action="store_true", help="print the zenoh configuration and exit")
    ro.set_defaults(func=cmd_router)

    b = sub.add_parser("bench", help="run benchmarks and print measured figures")
    b.add_argument("names", nargs="*")
    b.add_argument("--quick", action="store_true", help="fewer samples")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)

    from sim.experiment import register as register_experiment  # qnav experiment

    register_experiment(sub)
    from sim.tune import register as register_tune  # qnav tune
    register_tune(sub)

    sc = sub.add_parser("schemas", help="wire contract tools")
    scs = sc.add_subparsers(dest="sub", required=True)
    ex = scs.add_parser("export", help="write JSON Schema for every message")
    ex.add_argument("dir")
    ex.set_defaults(func=cmd_schemas)

    from services.tools import register as register_tools  # ls, tap, hz, record, replay

    register_tools(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    _setup_logging(args.verbose)
    if (getattr(args, "cmd", None) == "router" and not args.listen
            and not (args.zenoh_config or os.environ.get("QNAV_ZENOH_CONFIG"))):
        args.listen = ["tcp/127.0.0.1:7447"]  # a config file says where it listens
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
