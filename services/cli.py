"""The ``qnav`` command line.

It only parses and calls: every command is a function of the launcher
(``services/launch``), the lab (``services/lab``), the tools
(``services/tools``) or the world (``sim``).  Library code raises
:class:`~services.runtime.errors.QnavError` (and its kin: parameter,
scenario, security and bus errors) with one line naming what was wrong;
:func:`main` prints that line and exits with the error's status (2: bad
input, 3: nothing answered, 1: refused).  Nothing imports this module.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys


def _setup_logging(verbose: int) -> None:
    level = os.environ.get("QNAV_LOG", "").upper() or ("DEBUG" if verbose > 1 else "INFO" if verbose else "WARNING")
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)


# ------------------------------------------------------------------ argument checks
class _Parser(argparse.ArgumentParser):
    """An argument error is one line (``qnav run: argument --seed: ...``) and exit status 2, no usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message} (see {self.prog} --help)\n")


def _count(text: str) -> int:
    """A whole number, 0 or more (an index, a seed)."""
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if n < 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be 0 or more")
    return n


def _positive_int(text: str) -> int:
    n = _count(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"{text!r}: must be 1 or more")
    return n


def _seeds(text: str) -> tuple[int, ...]:
    """Seeds: comma-separated whole numbers 0 or more and ranges ``A-B`` (both
    included), e.g. ``100-107`` or ``3,21,40-42``; in the order given, a seed
    given twice run once; at most 1000 in all."""
    out: list[int] = []
    for part in text.split(","):
        lo, sep, hi = (x.strip() for x in part.partition("-"))
        if not lo or (sep and not hi):
            raise argparse.ArgumentTypeError(f"{text!r}: seeds are whole numbers 0 or more, or ranges A-B, "
                                             f"separated by commas")
        a = _count(lo)
        b = _count(hi) if sep else a
        if b < a:
            raise argparse.ArgumentTypeError(f"{part.strip()!r}: a range goes up (A-B with A <= B)")
        out.extend(range(a, min(b, a + 1000) + 1))
        if len(dict.fromkeys(out)) > 1000:
            raise argparse.ArgumentTypeError(f"{text!r}: at most 1000 seeds")
    return tuple(dict.fromkeys(out))


def _seconds(text: str) -> float:
    """A finite number of seconds above 0 (not nan, inf, 0 or negative)."""
    import math

    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: must be a finite number of seconds above 0")
    return v


def _port(text: str) -> int:
    n = _count(text)
    if not 1 <= n <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: a TCP port is 1 to 65535")
    return n


def _check_out(path: str | None, flag: str = "--out") -> None:
    """``--out`` must be a directory this process can write in: made if missing and tried with a
    scratch file, before any work, so that a result is never lost at the end."""
    import tempfile

    from services.runtime.errors import QnavError

    if not path:
        return
    if os.path.exists(path) and not os.path.isdir(path):
        raise QnavError(f"{flag} {path}: exists and is not a directory")
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        raise QnavError(f"{flag} {path}: not a directory that can be written ({e.strerror or e})") from None


def _check_start(scenario, start: int) -> None:
    from services.launch.trial import check_trial_args

    check_trial_args(scenario, start, 0, 1.0)


def _check_params(path: str | None) -> dict:
    """The --params file and the QNAV_<SERVICE>_<PARAM> variables, every value validated (one line otherwise)."""
    from services.launch.config import file_and_env_params

    return file_and_env_params(path)


# ------------------------------------------------------------------ the bus
def _add_bus_args(p: argparse.ArgumentParser, identity: str | None) -> None:
    """The one set of bus options every command that talks to the bus takes."""
    p.add_argument("--connect", action="append", default=None,
                   help="zenoh endpoint, e.g. tcp/HOST:7447 (repeatable; default tcp/127.0.0.1:7447 unless a "
                        "config file says where)")
    p.add_argument("--zenoh-mode", default="client", choices=("client", "peer"))
    p.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file (default: $QNAV_ZENOH_CONFIG)")
    p.add_argument("--tls-dir", help="directory of deploy/make-certs.sh (ca.pem, NAME/cert.pem, NAME/key.pem): "
                                     "connect with mutual TLS (default: $QNAV_TLS_DIR)")
    p.add_argument("--tls-name", help="the certificate (identity) to present"
                                      + (f" (default: {identity})" if identity else " (default: $QNAV_TLS_NAME)"))


def _bus(a, identity: str | None = None):
    """The :class:`BusOptions` of a command's flags; ``identity``: the certificate
    when neither --tls-name nor $QNAV_TLS_NAME names one."""
    from services.runtime.bus import BusOptions

    return BusOptions(connect=tuple(a.connect or ()), mode=a.zenoh_mode, config_file=a.zenoh_config,
                      tls_dir=a.tls_dir, identity=a.tls_name or os.environ.get("QNAV_TLS_NAME") or identity)


def _add_ros_args(p) -> None:
    p.add_argument("--ros-connect", action="append", default=None, metavar="ENDPOINT",
                   help="the robot's rmw_zenoh router (default tcp/127.0.0.1:7447, where rmw_zenohd listens)")
    p.add_argument("--ros-mode", choices=("client", "peer"), default="client",
                   help="the ROS 2 session's Zenoh mode (rmw_zenoh's own nodes are peers)")


def _operator(a):
    return _bus(a, identity="operator")


# ------------------------------------------------------------------ commands
def _check_camera(params: dict | None, camera: str | None) -> None:
    """``--camera model`` (or ``base.camera: model``): the sensor model must load, before any trial."""
    from services.runtime.errors import QnavError

    base = (params or {}).get("base") or {}
    if (camera or base.get("camera")) != "model":
        return
    from sim.sensor_model import SensorModel

    try:
        SensorModel.load(base.get("sensor_model"))
    except ValueError as e:
        raise QnavError(f"--camera model: {e}") from None


def cmd_run(a) -> int:
    from services.launch.trial import run_trial
    from sim.scenario import load_scenario

    _check_out(a.out)
    scenario = load_scenario(a.scenario)
    _check_start(scenario, a.start)
    params = _check_params(a.params)
    if not a.ros2:
        _check_camera(params, a.camera)
    if a.ros2 and (a.camera or ((params or {}).get("base") or {}).get("camera") not in (None, "render")):
        from services.runtime.errors import QnavError
        raise QnavError("--camera (base.camera) is the simulator's own camera; with --ros2 the ROS 2 robot's "
                        "camera is used")
    log_dir = os.path.join(a.out, "logs") if a.out else None
    if a.ros2:  # through the ROS 2 boundary: the simulator as a ROS 2 robot, the bridge (issue 16)
        from services.launch.ros2sim import run_ros2_trial

        rec = run_ros2_trial(a.scenario, a.start, a.seed, clock="lockstep", max_time=a.max_time, preset=a.ros2,
                             log_dir=log_dir, params_path=a.params)
    else:
        rec = run_trial(scenario, start=a.start, seed=a.seed, mode=a.mode, max_time=a.max_time,
                        params=params, log_dir=log_dir, camera=a.camera)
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
    from services.launch.process import run_service

    ok = run_service(a.name, _bus(a, identity=a.instance or a.name), robot=a.robot, instance=a.instance,
                     seed=a.seed, clock=a.clock, dt=a.dt, scenario_path=a.scenario, params_path=a.params,
                     params_json=a.params_json, flags=a.set)
    # a real-time service ends when it is stopped; a lockstep one when the run ends
    return 0 if ok or a.clock == "realtime" else 1


def cmd_param(a) -> int:
    from services.tools.param import param_request

    if a.op == "set" and a.value is None:
        print("qnav param set SERVICE NAME VALUE: a value is needed", file=sys.stderr)
        return 2
    if a.op == "get" and a.value is not None:
        print("qnav param get SERVICE NAME takes no value", file=sys.stderr)
        return 2
    opts = _operator(a)
    bus = opts.open("qnav param")
    try:
        rep = param_request(bus, a.robot, a.service, a.op, a.name, a.value, timeout=a.timeout, sender=opts.identity)
    finally:
        bus.close()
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


def cmd_teleop(a) -> int:
    from services.launch.process import run_teleop

    quiet = a.quiet or not sys.stdin.isatty()
    run_teleop(_bus(a, identity=a.instance or "teleop"), robot=a.robot, instance=a.instance, params_path=a.params,
               flags=a.set, say=None if quiet else (lambda line: print(line, file=sys.stderr, flush=True)))
    return 0


def cmd_sim(a) -> int:
    from services.launch.config import load_params_file
    from services.launch.trial import run_sim_process
    from sim.scenario import load_scenario

    from services.launch.config import check_params

    scenario = load_scenario(a.scenario)
    _check_start(scenario, a.start)
    params = load_params_file(a.params)
    check_params(params, a.params or "parameters")
    if a.ros2:
        from services.launch.ros2sim import run_ros2_sim

        rec = run_ros2_sim(scenario, a.start, a.seed, _bus(a, identity="referee"), ros_connect=tuple(a.ros_connect or ()),
                           ros_mode=a.ros_mode, preset=a.ros2, clock=a.clock, max_time=a.max_time, params=params,
                           record_path=a.record)
    else:
        rec = run_sim_process(scenario, a.start, a.seed, _bus(a, identity="base"), clock=a.clock,
                              max_time=a.max_time, params=params, record_path=a.record)
    print(json.dumps(rec), flush=True)
    return 0 if rec["reached"] else 1


def cmd_bridge(a) -> int:
    from services.ros2_bridge.runtime import run_bridge

    ok = run_bridge(a.preset, _bus(a, identity="base"), ros_connect=tuple(a.ros_connect or ()), ros_mode=a.ros_mode,
                    clock=a.clock, robot=a.robot, seed=a.seed, dt=a.dt)
    return 0 if ok else 1


def cmd_up(a) -> int:
    from services.launch.up import up
    from sim.scenario import load_scenario

    _check_out(a.out)
    _check_start(load_scenario(a.scenario), a.start)
    _check_params(a.params)
    rc, rec = up(a.scenario, start=a.start, seed=a.seed, port=a.port, max_time=a.max_time, params_path=a.params,
                 out=a.out, once=a.once, restart=a.restart, ros2=a.ros2)
    if rec is not None and a.once:
        from services.launch.up import outcome_line

        print(outcome_line(rec))
    return rc


def cmd_swap(a) -> int:
    from services.launch.swap import request_swap

    opts = _operator(a)
    bus = opts.open("qnav swap")
    try:
        rep = request_swap(bus, a.name, robot=a.robot, timeout=a.timeout, sender=opts.identity)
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
    from services.launch.router import printable_config, router_config, run_router

    listen = a.listen
    if not listen and not (a.zenoh_config or os.environ.get("QNAV_ZENOH_CONFIG")):
        listen = ["tcp/127.0.0.1:7447"]  # a config file says where it listens
    conf = router_config(listen=listen, connect=a.connect, config_file=a.zenoh_config, tls_dir=a.tls_dir,
                         identity=a.tls_name, acl=a.acl, trust=a.trust)
    if a.print_config:
        print(json.dumps(printable_config(conf), indent=2))
        return 0
    run_router(conf)
    return 0


def cmd_schemas(a) -> int:
    from schemas.export import export

    paths = export(a.dir)
    print(f"wrote {len(paths)} schemas to {a.dir}")
    return 0


def _range(text: str) -> tuple[float, float]:
    """``LO,HI`` or one value for both (argparse type)."""
    parts = text.split(",")
    try:
        vals = [float(x) for x in parts]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LO,HI or one number") from None
    if len(vals) == 1:
        vals *= 2
    if len(vals) != 2:
        raise argparse.ArgumentTypeError(f"{text!r}: expected LO,HI or one number")
    return vals[0], vals[1]


def _irange(text: str) -> tuple[int, int]:
    lo, hi = _range(text)
    if lo != int(lo) or hi != int(hi):
        raise argparse.ArgumentTypeError(f"{text!r}: expected whole numbers")
    return int(lo), int(hi)


def _scales(text: str) -> tuple[float, ...]:
    try:
        return tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected scales like 1,2") from None


def cmd_scenarios_generate(a) -> int:
    from dataclasses import fields

    from services.runtime.errors import QnavError
    from sim.generate import GenerationError, GenOptions, generate, write_scenarios

    given = {f.name: getattr(a, f.name) for f in fields(GenOptions) if getattr(a, f.name, None) is not None}
    try:
        options = GenOptions(**given)
    except ValueError as e:
        raise QnavError(f"qnav scenarios generate: {e}") from None
    if a.count < 1:
        raise QnavError("qnav scenarios generate: --count must be at least 1")
    classes = a.cls or [1, 2, 3, 4]
    total = 0
    for c in classes:
        try:
            scenarios = generate(c, a.count, a.seed, options=options)
        except GenerationError as e:
            raise QnavError(f"qnav scenarios generate: {e}") from None
        out = os.path.join(a.out, f"class{c}") if len(classes) > 1 else a.out
        paths = write_scenarios(scenarios, out)
        total += len(paths)
        print(f"class {c}: {len(paths)} scenarios in {out}")
    print(f"wrote {total} scenario files, each checked feasible from every start")
    return 0


def cmd_sensor_model(a) -> int:
    from services.lab import sensor_fit
    from sim.scenario import load_scenario

    for path in a.scenarios:
        load_scenario(path)  # a bad file: one line before any trial
    if a.sub == "fit":
        if os.path.isdir(a.out):
            from services.runtime.errors import QnavError
            raise QnavError(f"--out {a.out}: is a directory; the model is one JSON file")
        _check_out(os.path.dirname(os.path.abspath(a.out)))
        command = "qnav sensor-model fit " + " ".join(sys.argv[3:]) if len(sys.argv) > 3 else ""
        fitted = sensor_fit.run_fit(a.scenarios, a.out, trials=a.trials, seed=a.seed, max_time=a.max_time,
                                    workers=a.workers, quiet=a.quiet, command=command)
        print(json.dumps(fitted) if a.json else f"wrote {a.out}: {fitted['labels_in_view']} label sides in view "
              f"in {fitted['frames']} frames of {fitted['trials']} trials, {fitted['found']} found by the detector")
        return 0
    try:
        res = sensor_fit.run_check(a.scenarios, a.model, trials=a.trials, seed=a.seed, max_time=a.max_time,
                                   workers=a.workers, quiet=a.quiet)
    except ValueError as e:
        from services.runtime.errors import QnavError
        raise QnavError(str(e)) from None
    if a.json:
        print(json.dumps(res))
    else:
        print(f"{res['labels']} label sides in view: {res['found']} found by the detector, "
              f"{res['predicted']} predicted by the model")
        if res["pairs"]:
            print(f"{res['pairs']} sides in two frames running (in cells found neither always nor never): the "
                  f"same outcome in {100 * res['same_outcome']:.1f} %, the model "
                  f"{100 * res['same_outcome_predicted']:.1f} %")
        for b in res["by_height"]:
            lo, hi = b["height_px"]
            print(f"  bars {lo:g}-{hi:g} px: {b['labels']:6d} in view, {b['found']:6d} found, "
                  f"{b['predicted']:8.1f} predicted")
    return 0


def cmd_graph(a) -> int:
    from services.launch.graph import service_graph, to_dot, to_mermaid, to_text

    g = service_graph(a.services or None)
    text = {"text": to_text, "dot": to_dot, "mermaid": to_mermaid}[a.format](g)
    if a.out:
        with open(a.out, "w") as f:
            f.write(text)
        print(f"wrote {a.out}")
    else:
        print(text, end="" if text.endswith("\n") else "\n")
    if a.check:
        problems = g.problems()
        for p in problems:
            print(f"qnav graph: {p}", file=sys.stderr)
        return 1 if problems else 0
    return 0


def cmd_bench(a) -> int:
    from services.lab.bench import run_benches

    if a.realistic:
        from services.lab.bench_vision import realistic_table, run_realistic
        from services.runtime.errors import QnavError

        if a.names not in ([], ["vision"]):
            raise QnavError("--realistic is a mode of the Vision bench: qnav bench vision --realistic")
        if a.seeds is not None:
            from services.lab.bench_vision import run_realistic_seeds

            if a.seed is not None:
                raise QnavError("give --seed or --seeds, not both")
            res = run_realistic_seeds(a.seeds, quick=a.quick, n=a.frames)
        else:
            res = run_realistic(quick=a.quick, seed=3 if a.seed is None else a.seed, n=a.frames)
        print(json.dumps({"vision-realistic": res}) if a.json else realistic_table(res))
        return 0
    if a.seed is not None or a.seeds is not None or a.frames is not None:
        from services.runtime.errors import QnavError
        raise QnavError("--seed, --seeds and --frames are options of the realistic Vision bench: "
                        "qnav bench vision --realistic")
    results = run_benches(a.names or None, quick=a.quick)
    if a.json:
        print(json.dumps(results))
    else:
        for name, figs in results.items():
            print(f"[{name}]")
            for k, v in figs.items():
                print(f"  {k}: {v}")
    return 0


def cmd_experiment(a) -> int:
    from services.lab.experiment import read_records, run_experiment, table_rows
    from services.launch.config import file_and_env_params
    from services.runtime.errors import QnavError

    if a.trials < 1:
        raise QnavError("qnav experiment: --trials must be at least 1")
    if a.plots:
        _need_extra("qnav experiment", "matplotlib", "lab", "for its plots (or --plots 0)")
    if a.cluster:
        _need_extra("qnav experiment", "distributed", "lab", "for --cluster")
    _check_out(a.out)
    params = file_and_env_params(a.params)
    if a.camera:
        from services.launch.config import merge_params
        from services.launch.trial import camera_params

        params = merge_params(params, camera_params(a.camera))
    _check_camera(params, None)
    try:
        summary = run_experiment(a.scenarios, trials=a.trials, workers=a.workers, seed=a.seed, mode=a.mode,
                                 out=a.out, max_time=a.max_time, resume=a.resume, overwrite=a.overwrite,
                                 plots=a.plots, params=params, trial_timeout=a.trial_timeout, quiet=a.quiet,
                                 cluster=a.cluster)
    except KeyboardInterrupt:
        return _interrupted(os.path.join(a.out, "trials.jsonl"), len(read_records(os.path.join(a.out, "trials.jsonl"))),
                            "trials", "finishes the experiment")
    if a.json:
        print(json.dumps(summary))
    else:
        print("\n".join(table_rows(summary)))
        print(f"\nwrote {os.path.join(a.out, 'trials.jsonl')}, summary.json, table.md"
              + (" and plots/" if a.plots else ""))
    return 0


def _interrupted(path: str, done: int, what: str, resume: str) -> int:
    """Ctrl-C in a long lab command: say what is kept and how to go on; exit status 130."""
    print(f"\ninterrupted: {done} {what} are kept in {path}; the same command with --resume {resume}",
          file=sys.stderr)
    return 130


def _need_extra(what: str, module: str, extra: str, why: str = "") -> None:
    """One line before any work when an optional dependency (pyproject's extras) is not installed."""
    import importlib.util

    from services.runtime.errors import QnavError

    if importlib.util.find_spec(module) is None:
        raise QnavError(f"{what}: needs {module}{' ' + why if why else ''}, the {extra} extra: "
                        f"pip install 'qnav[{extra}]' (uv run installs it for development)")


def cmd_tune(a) -> int:
    from services.lab.tune import read_jsonl, run_tune

    _need_extra("qnav tune", "cma", "lab")
    if a.cluster:
        _need_extra("qnav tune", "distributed", "lab", "for --cluster")
    _check_out(a.out)
    _check_camera(None, a.camera)
    try:
        r = run_tune(a.scenarios, budget=a.budget, out=a.out, holdout=a.holdout or (), trials=a.trials,
                     workers=a.workers, seed=a.seed, mode=a.mode, max_time=a.max_time, popsize=a.popsize,
                     sigma0=a.sigma0, time_weight=a.time_weight, trial_timeout=a.trial_timeout, resume=a.resume,
                     overwrite=a.overwrite, quiet=a.quiet, recheck=a.recheck, recheck_trials=a.recheck_trials,
                     cluster=a.cluster, camera=a.camera)
    except KeyboardInterrupt:
        return _interrupted(os.path.join(a.out, "evals.jsonl"), len(read_jsonl(os.path.join(a.out, "evals.jsonl"))),
                            "evaluations", "continues the search")
    if a.json:
        print(json.dumps(r))
    else:
        for who in ("default", "best"):
            e = r[who]
            for phase in ("train", "holdout"):
                if e[phase]:
                    print(f"{who:8s} {phase:8s} success {100 * e[phase]['success_rate']:5.1f}%  median sim time "
                          f"{e[phase]['median_sim_time_s']} s  score {e[phase]['score']:.4f}")
        print(f"wrote {os.path.join(a.out, 'best.yaml')}, report.md, report.json, evals.jsonl")
    return 0


def cmd_cluster(a) -> int:
    _need_extra(f"qnav cluster {a.sub}", "distributed", "lab")
    from services.lab import cluster

    if a.sub == "scheduler":
        return cluster.run_scheduler(host=a.host, port=a.port, http_port=a.http_port)
    return cluster.run_worker(a.scheduler, nworkers=a.nworkers, host=a.host, name=a.name,
                              death_timeout=a.death_timeout, memory_limit=a.memory_limit)


def _cmd(module: str, name: str):
    """A command of ``module``, imported only when it runs."""
    def run(a) -> int:
        import importlib

        return getattr(importlib.import_module(module), name)(a)

    return run


def _tool(module: str, name: str):
    """A live-traffic tool's command, imported only when it runs; it gets its bus options as ``a.bus``."""
    def run(a) -> int:
        import importlib

        a.bus = _bus(a)
        return getattr(importlib.import_module(module), name)(a)

    return run


# ------------------------------------------------------------------ parser
def build_parser() -> argparse.ArgumentParser:
    from services.core.robot import STEP_S

    p = _Parser(prog="qnav", description="qualitative landmark-based robot navigation")
    p.add_argument("-v", "--verbose", action="count", default=0)
    sub = p.add_subparsers(dest="cmd", required=True)

    r = sub.add_parser("run", help="run one trial to its end")
    r.add_argument("scenario")
    r.add_argument("--start", type=_count, default=0)
    r.add_argument("--seed", type=_count, default=0)
    r.add_argument("--mode", choices=("inproc", "zenoh"), default="inproc")
    r.add_argument("--max-time", type=_seconds, default=300.0, help="simulated seconds before the trial fails")
    r.add_argument("--out", help="directory for the trial record and service logs")
    r.add_argument("--params", help="YAML file of parameters: {service: {name: value}}")
    r.add_argument("--json", action="store_true", help="print the trial record as JSON on the last line")
    r.add_argument("--camera", choices=("render", "model"), default=None,
                   help="render: frames rendered for Vision to search; model: the fast sensor mode, the labels "
                        "the detector would find from the truth (sim/sensor_model.py), for tuning and large "
                        "experiments (default: render, or base.camera of --params)")
    r.add_argument("--ros2", nargs="?", const="generic_pan_tilt", default=None, metavar="PRESET",
                   help="through ROS 2: the simulator as the preset's ROS 2 robot, the ROS 2 bridge as qnav's base, "
                        "every part a process, in lockstep (default preset generic_pan_tilt; --mode is not used)")
    r.set_defaults(func=cmd_run)

    s = sub.add_parser("service", help="run one service as its own process over Zenoh")
    s.add_argument("name")
    s.add_argument("--robot", default="r1")
    s.add_argument("--instance", help="instance name (default: the service's name)")
    _add_bus_args(s, "the instance's name")
    s.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    s.add_argument("--seed", type=_count, default=0)
    s.add_argument("--dt", type=_seconds, default=STEP_S, help=f"lockstep step, simulated seconds (default {STEP_S:g})")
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
    _add_bus_args(pa, "$QNAV_TLS_NAME, else operator")
    pa.add_argument("--timeout", type=_seconds, default=5.0, help="seconds to wait for the service's answer")
    pa.add_argument("--json", action="store_true", help="print the whole reply as JSON")
    pa.set_defaults(func=cmd_param)

    te = sub.add_parser("teleop", help="teleoperation: bid 1.0 for motion from commands on stdin")
    te.add_argument("--robot", default="r1")
    te.add_argument("--instance", help="bidder name (default: teleop; it must be one of the Coordinator's caps)")
    _add_bus_args(te, "the instance name, else teleop")
    te.add_argument("--params", help="YAML file of parameters: {service: {name: value}}")
    te.add_argument("--set", action="append", default=None, metavar="NAME=VALUE", help="set a parameter (repeatable)")
    te.add_argument("--quiet", action="store_true", help="no prompt or echo on stderr")
    te.set_defaults(func=cmd_teleop)

    sm = sub.add_parser("sim", help="run the simulated robot as its own process over Zenoh")
    sm.add_argument("scenario")
    sm.add_argument("--start", type=_count, default=0)
    sm.add_argument("--seed", type=_count, default=0)
    _add_bus_args(sm, "base")
    sm.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime")
    sm.add_argument("--max-time", type=_seconds, default=300.0)
    sm.add_argument("--params")
    sm.add_argument("--record", help="write the trial record here")
    sm.add_argument("--ros2", nargs="?", const="generic_pan_tilt", default=None, metavar="PRESET",
                    help="be a ROS 2 robot over rmw_zenoh instead (the topics of a robot preset: a file or a shipped "
                         "name, default generic_pan_tilt); `qnav bridge` connects it to qnav")
    _add_ros_args(sm)
    sm.set_defaults(func=cmd_sim)

    br = sub.add_parser("bridge", help="the ROS 2 base bridge: a ROS 2 robot (rmw_zenoh) as qnav's base")
    br.add_argument("--preset", required=True,
                    help="robot preset: a YAML file or a shipped name (turtlebot4, generic_pan_tilt)")
    br.add_argument("--robot", default="r1")
    _add_bus_args(br, "base")
    _add_ros_args(br)
    br.add_argument("--clock", choices=("realtime", "lockstep"), default="realtime",
                    help="lockstep: follow the robot's /clock one step a command (a simulated robot)")
    br.add_argument("--seed", type=_count, default=0)
    br.add_argument("--dt", type=_seconds, default=STEP_S)
    br.set_defaults(func=cmd_bridge)

    up = sub.add_parser("up", help="start router, simulator and every service as processes, in real time")
    up.add_argument("scenario")
    up.add_argument("--start", type=_count, default=0)
    up.add_argument("--seed", type=_count, default=0)
    up.add_argument("--port", type=_port, default=None,
                    help="router port on 127.0.0.1 (default 7447: where every tool connects by default)")
    up.add_argument("--max-time", type=_seconds, default=300.0)
    up.add_argument("--params")
    up.add_argument("--out", help="directory for logs, the trial record and processes.json (peak memory)")
    up.add_argument("--once", action="store_true",
                    help="end with the trial, with its status (scripts); default: stay up until Ctrl-C/SIGTERM")
    up.add_argument("--restart", choices=("on-failure", "always", "no"), default="on-failure",
                    help="restart policy of the router and every service (default on-failure, with back-off; "
                         "5 restarts within 60 s and a service is failed)")
    up.add_argument("--ros2", nargs="?", const="generic_pan_tilt", default=None, metavar="PRESET",
                    help="the simulator as the preset's ROS 2 robot on a ROS 2 router of its own (the next port) and "
                         "the ROS 2 bridge as qnav's base (default preset generic_pan_tilt)")
    up.set_defaults(func=cmd_up)

    sw = sub.add_parser("swap", help="replace a service's process in a running `qnav up` (new one first)")
    sw.add_argument("name")
    sw.add_argument("--robot", default="r1")
    sw.add_argument("--timeout", type=_seconds, default=30.0)
    _add_bus_args(sw, "$QNAV_TLS_NAME, else operator")
    sw.set_defaults(func=cmd_swap)

    ro = sub.add_parser("router", help="run an embedded zenoh router")
    ro.add_argument("--listen", action="append", default=None)
    ro.add_argument("--connect", action="append", default=None, help="another router to link to")
    ro.add_argument("--zenoh-config", help="a zenoh JSON5 configuration file (default: $QNAV_ZENOH_CONFIG); "
                                          "the other options override it")
    ro.add_argument("--tls-dir", help="directory of deploy/make-certs.sh: mutual TLS (default: $QNAV_TLS_DIR)")
    ro.add_argument("--tls-name", help="the certificate (identity) to present (default: $QNAV_TLS_NAME)")
    ro.add_argument("--acl", action="store_true",
                    help="access control: a certificate publishes only on keys of its own name, operator actions "
                         "need the operator role ($QNAV_OPERATORS); needs --tls-dir (see services/runtime/security.py)")
    ro.add_argument("--trust", action="append", default=None, metavar="NAME[=ID,...]",
                    help="with --acl: a peer router whose forwarded messages of these identities are accepted "
                         "(robot-router, offboard-router: their side's; and the operators)")
    ro.add_argument("--print-config", action="store_true", help="print the zenoh configuration and exit")
    ro.set_defaults(func=cmd_router)

    g = sub.add_parser("graph", help="the service graph: who publishes what to whom (from the services' declarations)")
    g.add_argument("services", nargs="*", help="only these services (default: the simulator and every trial service)")
    g.add_argument("--format", choices=("text", "dot", "mermaid"), default="text")
    g.add_argument("--out", help="write to this file instead of stdout")
    g.add_argument("--check", action="store_true", help="exit 1 if an input has no producer or an output no topic")
    g.set_defaults(func=cmd_graph)

    b = sub.add_parser("bench", help="run benchmarks and print measured figures")
    b.add_argument("names", nargs="*")
    b.add_argument("--quick", action="store_true", help="fewer samples")
    b.add_argument("--realistic", action="store_true",
                   help="vision only: frames through a real camera's defects (lens, blur, noise, JPEG, light, glare, "
                        "clutter, occlusion, perspective), per condition and combined")
    b.add_argument("--seed", type=_count, default=None, help="with --realistic: the frames' seed (default 3)")
    b.add_argument("--seeds", type=_seeds, default=None,
                   help="with --realistic: several seeds (100-107, 3,21, or both), one after another, the figures summed: "
                        "detection over all their labels, false identifications over all their frames")
    b.add_argument("--frames", type=_positive_int, default=None,
                   help="with --realistic: frames a condition (default 300, twice that without a label)")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)

    e = sub.add_parser("experiment", help="run many trials and write the paper's Table 1, a summary and plots")
    e.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="scenario files")
    e.add_argument("--trials", type=int, default=20, help="trials from every start of every scenario (default 20)")
    e.add_argument("--workers", type=_positive_int, default=None, help="worker processes (default: every core)")
    e.add_argument("--seed", type=_count, default=0, help="experiment seed; every trial's seed derives from it")
    e.add_argument("--mode", choices=("inproc", "zenoh"), default="inproc")
    e.add_argument("--out", default="experiment", help="output directory (default ./experiment)")
    e.add_argument("--max-time", type=_seconds, default=300.0, help="simulated seconds before a trial fails")
    e.add_argument("--trial-timeout", type=_seconds, default=None,
                   help="wall seconds before a trial is aborted (default 60 + 10 x max-time)")
    e.add_argument("--resume", action="store_true", help="finish the experiment in --out, skipping recorded trials")
    e.add_argument("--overwrite", action="store_true", help="discard the trials already in --out")
    e.add_argument("--plots", type=int, default=4, metavar="K", help="plot K sampled trials (default 4; 0: none)")
    e.add_argument("--params", help="YAML file of parameters: {service: {name: value}}")
    e.add_argument("--quiet", action="store_true", help="no progress bar")
    e.add_argument("--json", action="store_true", help="print the summary as JSON on the last line")
    e.add_argument("--cluster", metavar="tcp://HOST:8786",
                   help="run the trials on this Dask scheduler's workers (qnav cluster scheduler/worker; the "
                        "same records as a local run); --workers is then unused")
    e.add_argument("--camera", choices=("render", "model"), default=None,
                   help="render: frames rendered for Vision to search; model: the fast sensor mode, the labels "
                        "the detector would find from the truth (sim/sensor_model.py), for tuning and large "
                        "experiments (default: render, or base.camera of --params)")
    e.set_defaults(func=cmd_experiment)

    t = sub.add_parser("tune", help="CMA-ES search over the agents' bidding parameters; writes best.yaml")
    t.add_argument("scenarios", nargs="+", metavar="SCENARIO", help="training scenario files")
    t.add_argument("--budget", type=int, required=True, metavar="N",
                   help="evaluations in all, the defaults' included (a resume may raise it)")
    t.add_argument("--out", default="tune", metavar="DIR", help="output and state directory (default ./tune)")
    t.add_argument("--holdout", nargs="+", metavar="SCENARIO", help="scenarios to report the best on, never trained on")
    t.add_argument("--trials", type=int, default=1, metavar="K", help="trials from every start per evaluation (default 1)")
    t.add_argument("--workers", type=_positive_int, default=None, help="worker processes (default: every core)")
    t.add_argument("--seed", type=_count, default=0, help="seeds the trials and the optimiser")
    t.add_argument("--mode", choices=("inproc", "zenoh"), default="inproc")
    t.add_argument("--max-time", type=_seconds, default=300.0, help="simulated seconds before a trial fails")
    t.add_argument("--trial-timeout", type=_seconds, default=None,
                   help="wall seconds before a trial is aborted (default 60 + 10 x max-time)")
    t.add_argument("--popsize", type=int, default=None, help="CMA-ES population (default: cma's, 11 here)")
    t.add_argument("--sigma0", type=float, default=0.25, help="CMA-ES initial step, in normalised units (default 0.25)")
    t.add_argument("--time-weight", type=float, default=None,
                   help="score = success_rate - W x mean normalised time (default 0.5 / trials per evaluation)")
    t.add_argument("--recheck", type=int, default=0, metavar="K",
                   help="after the search, run the K best and the defaults again with new trial seeds and choose "
                        "the best over all their trials (default 0: the search's best)")
    t.add_argument("--recheck-trials", type=int, default=2, metavar="T",
                   help="trials from every training start per rechecked candidate (default 2)")
    t.add_argument("--resume", action="store_true", help="continue the search in --out")
    t.add_argument("--overwrite", action="store_true", help="discard the search in --out")
    t.add_argument("--quiet", action="store_true", help="no progress bar")
    t.add_argument("--json", action="store_true", help="print the report as JSON on the last line")
    t.add_argument("--cluster", metavar="tcp://HOST:8786",
                   help="run the trials on this Dask scheduler's workers (qnav cluster scheduler/worker; the "
                        "same records as a local run); --workers is then unused")
    t.add_argument("--camera", choices=("render", "model"), default="render",
                   help="render: frames rendered for Vision to search; model: the fast sensor mode, the labels "
                        "the detector would find from the truth (sim/sensor_model.py), for tuning and large "
                        "experiments (default render)")
    t.set_defaults(func=cmd_tune)

    cl = sub.add_parser("cluster", help="a Dask cluster for qnav experiment/tune --cluster: a scheduler, workers")
    cls = cl.add_subparsers(dest="sub", required=True)
    cs = cls.add_parser("scheduler", help="the scheduler (prints its address; until Ctrl-C or SIGTERM)")
    cs.add_argument("--host", default=None, help="the address to listen on (default: every interface)")
    cs.add_argument("--port", type=_count, default=8786, help="the port (default 8786; 0: any free one)")
    cs.add_argument("--http-port", type=_count, default=8787,
                    help="its HTTP server's port: /health, /metrics (default 8787; 0: any free one)")
    cs.set_defaults(func=cmd_cluster)
    cw = cls.add_parser("worker", help="worker processes of a scheduler, one trial at a time each (until Ctrl-C, "
                                       "SIGTERM or the scheduler is gone --death-timeout seconds)")
    cw.add_argument("scheduler", metavar="tcp://HOST:8786", help="the scheduler's address")
    cw.add_argument("--nworkers", type=_positive_int, default=None, help="worker processes (default: every core)")
    cw.add_argument("--host", default=None,
                    help="the address the scheduler reaches these workers on (default: the interface towards it)")
    cw.add_argument("--name", default=None, help="a name for these workers (NAME-0, NAME-1, ...)")
    cw.add_argument("--death-timeout", type=_seconds, default=60.0,
                    help="leave when the scheduler cannot be reached this long (default 60 s)")
    cw.add_argument("--memory-limit", default="auto",
                    help="per worker process, e.g. 4GiB (default auto: the memory over --nworkers)")
    cw.set_defaults(func=cmd_cluster)

    sc = sub.add_parser("schemas", help="wire contract tools")
    scs = sc.add_subparsers(dest="sub", required=True)
    ex = scs.add_parser("export", help="write JSON Schema for every message")
    ex.add_argument("dir")
    ex.set_defaults(func=cmd_schemas)

    scn = sub.add_parser("scenarios", help="scenario files")
    scns = scn.add_subparsers(dest="sub", required=True)
    gen = scns.add_parser("generate", help="write random scenario files of the paper's classes, each checked "
                                           "feasible for the robot's footprint from every start")
    gen.add_argument("--class", dest="cls", type=int, action="append", choices=(1, 2, 3, 4),
                     help="class (repeatable; default: all four, each in DIR/classN)")
    gen.add_argument("--count", type=int, default=40, help="scenarios per class (default 40)")
    gen.add_argument("--seed", type=int, default=0, help="generator seed; scenario i depends only on (seed, class, i)")
    gen.add_argument("--out", required=True, metavar="DIR")
    for name, typ, help_ in (
            ("arena_width", _range, "arena width range LO,HI m (default 6,12)"),
            ("arena_height", _range, "arena height range LO,HI m (default 6,12)"),
            ("starts", _irange, "starts per scenario LO,HI (default 3)"),
            ("start_heading", _range, "start heading range, degrees (default -180,180)"),
            ("target_scales", _scales, "target label scales drawn from (default 2: the paper's double-size target)"),
            ("target_label_z", _range, "target label centre height range, m (default 0.2,1.2)"),
            ("landmarks", _irange, "classes 3-4: landmarks besides the target LO,HI (default 6,14)"),
            ("landmark_scales", _scales, "other landmarks' scales drawn from (default 1,1,1,2)"),
            ("boxes", _irange, "class 2: small obstacles LO,HI (default 0,10)"),
            ("box_size", _range, "class 2: box side range, m (default 0.2,0.4)"),
            ("cluster_prob", float, "class 2: chance a box joins a cluster (default 0.35)"),
            ("walls", _irange, "class 4: walls LO,HI (default 1,4)")):
        gen.add_argument("--" + name.replace("_", "-"), dest=name, type=typ, default=None, help=help_)
    gen.set_defaults(func=cmd_scenarios_generate)

    smd = sub.add_parser("sensor-model", help="the fast sensor mode's model (--camera model): fit it to the rendered "
                                              "camera and the detector, or check it on other trials")
    sms = smd.add_subparsers(dest="sub", required=True)
    for name, help_ in (("fit", "run rendered trials, pair every label in view with the detector's findings, "
                                "write the model"),
                        ("check", "run rendered trials and compare the detector's findings with a model's "
                                  "predictions")):
        q = sms.add_parser(name, help=help_)
        q.add_argument("scenarios", nargs="+", metavar="SCENARIO")
        if name == "fit":
            q.add_argument("--out", required=True, metavar="JSON", help="the model file (sim/sensor_model.json is "
                                                                        "the one shipped)")
        else:
            q.add_argument("--model", default=None, metavar="JSON", help="the model (default: the shipped one)")
        q.add_argument("--trials", type=_positive_int, default=1, help="trials from every start (default 1)")
        q.add_argument("--seed", type=_count, default=0 if name == "fit" else 1,
                       help=f"trial seeds derive from it (default {0 if name == 'fit' else 1})")
        q.add_argument("--max-time", type=_seconds, default=120.0, help="simulated seconds a trial (default 120)")
        q.add_argument("--workers", type=_positive_int, default=None, help="processes (default: every core)")
        q.add_argument("--quiet", action="store_true", help="no progress lines")
        q.add_argument("--json", action="store_true")
        q.set_defaults(func=cmd_sensor_model)

    _add_tool_parsers(sub)
    return p


def _add_tool_parsers(sub) -> None:
    """``ls``, ``tap``, ``hz``, ``record``, ``replay``, ``rerun`` and ``foxglove`` (services/tools)."""
    ls = sub.add_parser("ls", help="the live services of each robot, with their latest status")
    _add_bus_args(ls, None)
    ls.add_argument("--robot", help="only this robot (default: every robot)")
    ls.add_argument("--wait", type=float, default=2.0,
                    help="seconds to gather liveliness tokens and status (ends earlier once every service reported)")
    ls.add_argument("--json", action="store_true", help="one JSON object: {robot: {service: {...}}}")
    ls.set_defaults(func=_tool("services.tools.live", "cmd_ls"))

    tap = sub.add_parser("tap", help="print live messages, decoded and validated (like ros2 topic echo)")
    tap.add_argument("keyexpr", nargs="?", default="qnav/**", help="key expression to tap (default qnav/**)")
    _add_bus_args(tap, None)
    tap.add_argument("--json", action="store_true", help="one JSON object a line")
    tap.add_argument("--count", type=int, help="stop after this many messages")
    tap.add_argument("--duration", type=float, help="stop after this many seconds")
    tap.add_argument("--no-frames", action="store_true", help="leave out camera frames")
    tap.add_argument("--rejected-only", action="store_true", help="show only messages that fail validation")
    tap.set_defaults(func=_tool("services.tools.live", "cmd_tap"))

    hz = sub.add_parser("hz", help="message rates and bandwidth per key")
    hz.add_argument("keyexpr", nargs="?", default="qnav/**")
    _add_bus_args(hz, None)
    hz.add_argument("--window", type=float, default=5.0, help="seconds of history each rate is computed over")
    hz.add_argument("--every", type=float, default=1.0, help="seconds between reports")
    hz.add_argument("--duration", type=float, help="stop after this many seconds")
    hz.add_argument("--json", action="store_true", help="one JSON report a line")
    hz.set_defaults(func=_tool("services.tools.live", "cmd_hz"))

    rec = sub.add_parser("record", help="record live messages to an MCAP file")
    rec.add_argument("file")
    rec.add_argument("keyexpr", nargs="?", default="qnav/**")
    _add_bus_args(rec, None)
    rec.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    rec.add_argument("--no-frames", action="store_true", help="leave out camera frames")
    rec.add_argument("--ros2", action="store_true",
                     help="a ROS 2 bag (MCAP, ros2msg schemas, CDR) of the ROS 2 topics on --ros-connect's router")
    rec.add_argument("--domain", type=_count, default=None, help="--ros2: only this ROS domain (default: every one)")
    rec.add_argument("--preset", help="--ros2: only the topics of this robot preset (a file or a shipped name), "
                                      "on its domain")
    _add_ros_args(rec)
    rec.set_defaults(func=_tool("services.tools.recorder", "cmd_record"))

    rp = sub.add_parser("replay", help="publish a recorded MCAP file back onto the bus")
    rp.add_argument("file")
    rp.add_argument("keyexpr", nargs="?", default="qnav/**", help="replay only the keys that match")
    _add_bus_args(rp, None)
    rp.add_argument("--speed", type=float, default=1.0, help="time scale (2: twice as fast; 0: as fast as possible)")
    rp.add_argument("--settle", type=float, default=0.5,
                    help="seconds to wait after connecting, so that subscribers are known before the first message")
    rp.add_argument("--quiet", action="store_true")
    rp.add_argument("--topics", help="a ROS 2 bag: only these topics (comma-separated; default: all)")
    rp.add_argument("--preset", help="a ROS 2 bag: only the sensors of this robot preset (odometry, camera, camera "
                                     "info, joint states, bumpers), on its domain")
    rp.add_argument("--domain", type=_count, default=None, help="a ROS 2 bag: the ROS domain to play it on (default: the one it was recorded on, else 0)")
    _add_ros_args(rp)  # a ROS 2 bag plays onto the ROS 2 router, as ros2 bag play does
    rp.set_defaults(func=_tool("services.tools.recorder", "cmd_replay"))

    rr = sub.add_parser("rerun", help="live traffic to the Rerun viewer or an .rrd file (map, camera, bids)")
    rr.add_argument("keyexpr", nargs="?", default="qnav/**")
    _add_bus_args(rr, None)
    rr.add_argument("--save", metavar="FILE.rrd", help="write the recording to this file")
    rr.add_argument("--serve", action="store_true", help="serve the recording over gRPC for a viewer to connect")
    rr.add_argument("--grpc-port", type=int, default=None, help="port for --serve (default rerun's 9876)")
    rr.add_argument("--spawn", action="store_true", help="start a local Rerun viewer")
    rr.add_argument("--duration", type=float, help="stop after this many seconds")
    rr.add_argument("--jpeg-quality", type=int, choices=range(0, 101), metavar="Q", default=75,
                    help="store camera frames as JPEG of this quality, 1-100 (default 75; 0: raw)")
    rr.set_defaults(func=_tool("services.tools.rerun_bridge", "cmd_rerun"))

    fx = sub.add_parser("foxglove", help="live traffic to the Foxglove app (Foxglove WebSocket: camera, every message)")
    fx.add_argument("keyexpr", nargs="?", default="qnav/**")
    _add_bus_args(fx, None)
    fx.add_argument("--host", default="127.0.0.1", help="address the WebSocket server listens on (default 127.0.0.1)")
    fx.add_argument("--port", type=_port, default=8765, help="its port (default 8765, Foxglove's)")
    fx.add_argument("--duration", type=_seconds, help="stop after this many seconds")
    fx.set_defaults(func=_tool("services.tools.foxglove_bridge", "cmd_foxglove"))
    _add_camera_parsers(sub)


def _add_camera_parsers(sub) -> None:
    """``labels``, ``detect``, ``calibrate`` and ``camera``: a real camera and printed labels (services/tools)."""
    lb = sub.add_parser("labels", help="printable landmark labels at their true size (PDF, or SVG for print shops)")
    lb.add_argument("codes", help="codes to print: 3,7,12-15 or all (1 to 30)")
    lb.add_argument("--paper", default="a4", choices=("a4", "letter"))
    lb.add_argument("--scale", type=float, default=1.0, help="1 (297 x 210 mm) or 2 (594 x 420 mm, tiled)")
    lb.add_argument("--out", help="output file (default labels.pdf, or labels.svg with --svg)")
    lb.add_argument("--svg", action="store_true", help="one SVG per label, the whole sheet with crop marks")
    lb.set_defaults(func=_cmd("services.tools.labels", "cmd_labels"))

    de = sub.add_parser("detect", help="find labels in image files: code, distance, heading (like apriltag_demo)")
    de.add_argument("images", nargs="+")
    de.add_argument("--calibration", help="camera calibration (OpenCV or ROS camera_info YAML): undistort, true fx")
    de.add_argument("--hfov", type=float, default=45.0, help="horizontal field of view, degrees, without a calibration")
    de.add_argument("--scale", type=float, default=1.0, help="the labels' printed scale (1 or 2)")
    de.add_argument("--label-scale", action="append", metavar="CODE=SCALE", help="one label's scale (repeatable)")
    de.add_argument("--pan", type=float, default=0.0, help="the camera's pan from the robot's heading, degrees")
    de.add_argument("--tilt", type=float, default=0.0, help="the camera's tilt, degrees up")
    de.add_argument("--json", action="store_true", help="one JSON object an image")
    de.set_defaults(func=_cmd("services.tools.detect", "cmd_detect"))

    ca = sub.add_parser("calibrate", help="camera calibration from chessboard images (writes OpenCV or ROS YAML)")
    ca.add_argument("images", nargs="+", help="image files or folders of them")
    ca.add_argument("--board", default="9x6", help="inner corners COLSxROWS (default 9x6)")
    ca.add_argument("--square", type=float, required=True, help="the side of a square, metres")
    ca.add_argument("--out", default="camera.yaml")
    ca.add_argument("--format", choices=("opencv", "ros"), help="file format (default opencv; ros if the name "
                                                                 "holds camera_info or ros)")
    ca.add_argument("--fisheye", action="store_true", help="the equidistant (fisheye) model")
    ca.add_argument("--name", default="camera", help="camera name in the file")
    ca.add_argument("--json", action="store_true")
    ca.set_defaults(func=_cmd("services.tools.calibrate", "cmd_calibrate"))

    cm = sub.add_parser("camera", help="publish a camera, a video or a folder of images as the robot's frames")
    src = cm.add_mutually_exclusive_group(required=True)
    src.add_argument("--device", type=int, help="OpenCV camera index")
    src.add_argument("--video", help="a video file (played once)")
    src.add_argument("--images", help="a folder of images (name order, played once)")
    cm.add_argument("--rate", type=float, help="frames per second (default: the video's, else 10)")
    cm.add_argument("--calibration", help="OpenCV or ROS camera_info YAML: frames are undistorted, fx..cy sent")
    cm.add_argument("--hfov", type=float, default=45.0, help="horizontal field of view without a calibration, deg")
    cm.add_argument("--pan", type=float, default=0.0, help="the fixed mount's pan, degrees left")
    cm.add_argument("--tilt", type=float, default=0.0, help="the fixed mount's tilt, degrees up")
    cm.add_argument("--size", help="ask a device for WIDTHxHEIGHT frames")
    cm.add_argument("--robot", default="r1")
    _add_bus_args(cm, "base")
    cm.set_defaults(func=_tool("services.tools.camera", "cmd_camera"))


def main(argv: list[str] | None = None) -> int:
    from services.runtime.errors import QnavError

    from services.launch.supervisor import follow_parent

    follow_parent()  # a supervised child ends with its supervisor
    args = build_parser().parse_args(argv)
    _setup_logging(args.verbose)
    try:
        return args.func(args)
    except QnavError as e:
        print(e, file=sys.stderr)
        return e.exit_code


if __name__ == "__main__":
    sys.exit(main())
