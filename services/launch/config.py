"""The parameter layers of a run, in one place for every command.

A service's parameters are, from lowest to highest precedence: its
``Params`` defaults, what the scenario tells the robot (its target, which
labels are printed larger), a YAML file (``--params``: ``{service: {name:
value}}``), a JSON object (``--params-json``), ``QNAV_<SERVICE>_<PARAM>``
environment variables and ``--set NAME=VALUE`` flags.  Every bad layer
raises :class:`~services.runtime.params.ParamError` with one line naming the
file, the service or the variable and what was wrong.

A parameters file is read like a scenario (``services/runtime/files.py``: at
most 1 MiB, YAML without aliases, bounded nodes and nesting), and
:func:`check_params` validates every service's values against its model
before a run starts: an unknown service, an unknown name or a refused value
is one line, not a failure halfway through.
"""
from __future__ import annotations

import json
import os
from typing import Any

from services.launch import registry
from services.runtime import files
from services.runtime.params import ParamError, env_params, merge_start_params
from sim.scenario import Scenario, load_scenario

# what a parameters file may name besides the services: the simulated base (sim/driver.py's DriverParams)
SIM_PARAMS = ("base",)


def scenario_params(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """What the services are told of a scenario: only what a user tells a
    real robot (the target's code, which labels are printed larger)."""
    scales = {str(lm.code): lm.scale for lm in scenario.landmarks if lm.scale != 1.0}
    return {"rescuer": {"target": scenario.target, "label_scales": scales}, "target_tracker": {"label_scales": scales},
            "vision": {"label_scales": scales}, "pilot": {"label_scales": scales},
            "visual_memory": {"label_scales": scales}, "map_manager": {"label_scales": scales}}


def merge_params(*layers: dict[str, dict[str, Any]] | None) -> dict[str, dict[str, Any]]:
    """Layers of ``{service: {name: value}}``, later ones winning name by name."""
    out: dict[str, dict[str, Any]] = {}
    for layer in layers:
        for svc, vals in (layer or {}).items():
            out.setdefault(svc, {}).update(vals)
    return out


def load_params_file(path: str | None) -> dict[str, dict[str, Any]]:
    """A ``--params`` YAML file: ``{service: {name: value}}`` ({} for no file)."""
    if not path:
        return {}
    import yaml

    try:
        data = files.load_yaml(files.read_text(path)) or {}
    except files.FileProblem as e:
        raise ParamError(f"{path}{f':{e.line}' if e.line else ''}: cannot read parameters: {e.reason}") from None
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        where = f"{path}:{mark.line + 1}" if mark else path
        raise ParamError(f"{where}: not valid YAML: {e.problem or e.context}") from None
    except yaml.YAMLError as e:
        raise ParamError(f"{path}: not valid YAML: {' '.join(str(e).split())}") from None
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ParamError(f"{path}: parameters must be a mapping of service name to a mapping of values")
    return data


def params_model(service: str):
    """The parameters model of a service a parameters file may name (ParamError for any other)."""
    if service == "base":
        from sim.driver import DriverParams

        return DriverParams
    if service not in registry.SERVICES:
        known = ", ".join(sorted([*registry.SERVICES, *SIM_PARAMS]))
        raise ParamError(f"unknown service {service!r} (known: {known})")
    return registry.load(service).Params


def check_values(service: str, values: dict[str, Any], source: str) -> None:
    """Validate ``{name: value}`` of one service against its model; ParamError naming ``source`` otherwise."""
    from pydantic import ValidationError

    try:
        Params = params_model(service)
    except ParamError as e:
        raise ParamError(f"{source}: {e}") from None
    for name in values:
        if name not in Params.model_fields:
            raise ParamError(f"{source}: {service}: unknown parameter {name!r} "
                             f"(known: {', '.join(sorted(Params.model_fields))})")
    try:
        Params(**values)
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(x) for x in err.get("loc", ())) or "?"
        raise ParamError(f"{source}: {service}: bad parameter {loc}: {err.get('msg', 'invalid')}") from None


def check_params(params: dict[str, dict[str, Any]], source: str = "parameters") -> None:
    """Validate every service's values of ``params`` (:func:`check_values`)."""
    for service, values in params.items():
        check_values(service, values, source)


def file_and_env_params(path: str | None, services: tuple[str, ...] = registry.DEFAULT_SERVICES) -> dict:
    """Parameters of every trial service from a file, overridden by ``QNAV_<SERVICE>_<PARAM>`` variables;
    every value is validated (:func:`check_params`), so a bad one is a ParamError before anything runs."""
    params = load_params_file(path)
    check_params(params, path or "parameters")
    for s in services:
        if any(k.startswith(f"QNAV_{s.upper()}_") for k in os.environ):
            env = env_params(s, registry.load(s).Params)
            for name, value in env.items():
                var = f"QNAV_{s.upper()}_{name.upper()}"
                check_values(s, {name: value}, f"environment variable {var}={os.environ.get(var, '')!r}")
            params.setdefault(s, {}).update(env)
            check_values(s, params[s], f"{path or 'parameters'} and the environment")
    return params


def start_params(name: str, params_cls, *, scenario_path: str | None = None, params_path: str | None = None,
                 params_json: str | None = None, flags: list[str] | None = None) -> dict:
    """One service's start parameters: defaults < scenario < file < JSON < environment < ``--set`` flags."""
    params: dict[str, Any] = {}
    if scenario_path:
        params.update(scenario_params(load_scenario(scenario_path)).get(name, {}))
    params.update(load_params_file(params_path).get(name, {}))
    if params_json:
        try:
            extra = json.loads(params_json)
        except json.JSONDecodeError as e:
            raise ParamError(f"{name}: --params-json is not valid JSON: {e}") from None
        if not isinstance(extra, dict):
            raise ParamError(f"{name}: --params-json must be a JSON object")
        params.update(extra)
    return merge_start_params(name, params_cls, file=params, flags=flags)
