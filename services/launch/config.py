"""The parameter layers of a run, in one place for every command.

A service's parameters are, from lowest to highest precedence: its
``Params`` defaults, what the scenario tells the robot (its target, which
labels are printed larger), a YAML file (``--params``: ``{service: {name:
value}}``), a JSON object (``--params-json``), ``QNAV_<SERVICE>_<PARAM>``
environment variables and ``--set NAME=VALUE`` flags.  Every bad layer
raises :class:`~services.runtime.params.ParamError` with one line naming the
file, the service or the variable and what was wrong.
"""
from __future__ import annotations

import json
import os
from typing import Any

from services.launch import registry
from services.runtime.params import ParamError, env_params, merge_start_params
from sim.scenario import Scenario, load_scenario


def scenario_params(scenario: Scenario) -> dict[str, dict[str, Any]]:
    """What the services are told of a scenario: only what a user tells a
    real robot (the target's code, which labels are printed larger)."""
    scales = {str(lm.code): lm.scale for lm in scenario.landmarks if lm.scale != 1.0}
    return {"rescuer": {"target": scenario.target}, "target_tracker": {"label_scales": scales},
            "vision": {"label_scales": scales}, "pilot": {"label_scales": scales},
            "visual_memory": {"label_scales": scales}}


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
        with open(path) as f:
            data = yaml.safe_load(f) or {}
    except OSError as e:
        raise ParamError(f"{path}: cannot read parameters: {e.strerror}") from None
    except yaml.YAMLError as e:
        raise ParamError(f"{path}: not valid YAML: {' '.join(str(e).split())}") from None
    if not isinstance(data, dict) or not all(isinstance(v, dict) for v in data.values()):
        raise ParamError(f"{path}: parameters must be a mapping of service name to a mapping of values")
    return data


def file_and_env_params(path: str | None, services: tuple[str, ...] = registry.DEFAULT_SERVICES) -> dict:
    """Parameters of every trial service from a file, overridden by ``QNAV_<SERVICE>_<PARAM>`` variables."""
    params = load_params_file(path)
    for s in services:
        if any(k.startswith(f"QNAV_{s.upper()}_") for k in os.environ):
            params.setdefault(s, {}).update(env_params(s, registry.load(s).Params))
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
