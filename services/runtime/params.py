"""Service parameters: set at start (file, environment, flags) and at run time over the bus.

Every service's parameters are one pydantic model (``Service.Params``, with
``validate_assignment=True``).  They come from, lowest precedence first:

1. the model's documented defaults;
2. a parameters file (``--params FILE``: ``{service: {name: value}}``) or
   ``--params-json`` (what ``qnav up`` and ``qnav run --mode zenoh`` pass);
3. environment variables ``QNAV_<SERVICE>_<PARAM>=value`` (upper case, e.g.
   ``QNAV_COORDINATOR_CAPS='{"pilot": 0.95, "teleop": 1.0}'`` or
   ``QNAV_PILOT_MAX_SPEED=0.3``);
4. flags ``--set name=value`` (repeatable).

A value is parsed as JSON when it parses (``0.3``, ``true``, ``{"a": 1}``),
else taken as a string.  ``name.key`` addresses one entry of a mapping
parameter (``--set caps.teleop=0.9``) or one field of a nested model.

At run time a node answers a :class:`~schemas.messages.ParamRequest` on
``qnav/<robot>/<anyone>/param`` whose ``service`` is its name, on
``qnav/<robot>/<service>/param_reply`` (see :func:`handle_request` and
``qnav param get|set``).  A set is validated by the model exactly as at
start; a bad value changes nothing and the reply names the parameter and
the reason.  After a good set the runtime calls the service's
``on_params_changed(name)``, for services that build state from a
parameter when they start (the arbiters' caps).

A parameter whose field says ``json_schema_extra={"run_time": "lower_only"}``
(the arbiters' ``caps``) can only be lowered at run time: a number no higher
than its start value, a mapping with no entry its start value lacks and
none above its start value (see :func:`check_lower_only`).  The start value
is the one the service had when the first run-time request reached it
(parameters change at run time only through requests).
"""
from __future__ import annotations

from services.runtime.errors import QnavError

import json
import math
import os
from typing import Any, Mapping

from pydantic import BaseModel, ValidationError

SCALARS = (bool, int, float, str, type(None))


class ParamError(QnavError, ValueError):
    """A parameter that does not exist or a value its model refuses; the
    message names the parameter and the reason."""


def _no_constant(c: str):
    raise ValueError(f"{c} is not a finite number")


def parse_value(text: str) -> Any:
    """JSON when ``text`` parses as JSON (finite numbers only), else the string itself."""
    try:
        return json.loads(text, parse_constant=_no_constant)
    except ValueError:
        return text


def _reason(e: ValidationError) -> str:
    err = e.errors()[0]
    loc = ".".join(str(x) for x in err.get("loc", ()))
    msg = err.get("msg", "invalid")
    return f"{msg} (at {loc})" if loc else msg


def field_names(Params: type[BaseModel]) -> list[str]:
    return sorted(Params.model_fields)


def _check_name(Params: type[BaseModel], service: str, name: str) -> tuple[str, str | None]:
    head, _, sub = name.partition(".")
    if head not in Params.model_fields:
        known = ", ".join(field_names(Params)) or "none"
        raise ParamError(f"{service}: unknown parameter {head!r} (known: {known})")
    return head, (sub or None)


def _default(Params: type[BaseModel], head: str) -> Any:
    return Params.model_fields[head].get_default(call_default_factory=True)


def _with_entry(current: Any, head: str, sub: str, value: Any, service: str) -> Any:
    """``current`` (a mapping or a model) with entry ``sub`` replaced by ``value``."""
    if isinstance(current, BaseModel):
        return {**current.model_dump(), sub: value}
    if isinstance(current, Mapping):
        return {**current, sub: value}
    raise ParamError(f"{service}: parameter {head!r} is not a mapping, so {head}.{sub} does not exist")


# ------------------------------------------------------------------ at start
def env_params(service: str, Params: type[BaseModel], environ: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The parameters of ``service`` given as ``QNAV_<SERVICE>_<PARAM>`` environment variables.

    A variable with the service's prefix that names no parameter is an error,
    so a misspelt variable is never silently ignored."""
    environ = os.environ if environ is None else environ
    prefix = f"QNAV_{service.upper()}_"
    by_upper = {n.upper(): n for n in Params.model_fields}
    out: dict[str, Any] = {}
    for var in sorted(environ):
        if not var.startswith(prefix):
            continue
        rest = var[len(prefix):]
        name = by_upper.get(rest)
        if name is None:
            known = ", ".join(f"{prefix}{u}" for u in sorted(by_upper)) or "none"
            raise ParamError(f"{service}: environment variable {var} names no parameter (known: {known})")
        out[name] = parse_value(environ[var])
    return out


def flag_params(assignments: list[str] | None) -> list[tuple[str, Any]]:
    """``["name=value", ...]`` (the ``--set`` flags) as ``(name, parsed value)`` pairs."""
    out = []
    for a in assignments or ():
        name, sep, text = a.partition("=")
        if not sep or not name.strip():
            raise ParamError(f"--set {a!r}: expected name=value")
        out.append((name.strip(), parse_value(text)))
    return out


def merge_start_params(service: str, Params: type[BaseModel], *, file: Mapping[str, Any] | None = None,
                       environ: Mapping[str, str] | None = None, flags: list[str] | None = None) -> dict[str, Any]:
    """The start parameters of a service: file < environment < flags (defaults below all).

    Only names are checked here; the values are validated when the service's
    model is built from the result."""
    params: dict[str, Any] = dict(file or {})
    layers = list(env_params(service, Params, environ).items()) + flag_params(flags)
    for name, value in layers:
        head, sub = _check_name(Params, service, name)
        if sub is None:
            params[head] = value
        else:
            current = params.get(head, _default(Params, head))
            params[head] = _with_entry(current, head, sub, value, service)
    return params


def build(cls, service: str, params: dict[str, Any]):
    """``cls(params)``, with a refused value reported as a :class:`ParamError`."""
    try:
        return cls(params)
    except ValidationError as e:
        err = e.errors()[0]
        loc = ".".join(str(x) for x in err.get("loc", ())) or "?"
        raise ParamError(f"{service}: bad parameter {loc}: {err.get('msg', 'invalid')}") from None


# ------------------------------------------------------------------ at run time
def wire_value(value: Any) -> bool | int | float | str | None:
    """A parameter's value as a ParamReply carries it: a scalar as itself,
    anything else (mapping, list, model) as a JSON string."""
    if isinstance(value, BaseModel):
        return value.model_dump_json()
    if isinstance(value, SCALARS) and not (isinstance(value, float) and not math.isfinite(value)):
        return value
    return json.dumps(value, sort_keys=True, default=str)


def get_param(p: BaseModel, service: str, name: str) -> Any:
    """The value of ``name`` (``"*"``: all parameters as a JSON string; ``a.b``: one entry)."""
    if name == "*":
        return json.dumps(p.model_dump(mode="json"), sort_keys=True)
    head, sub = _check_name(type(p), service, name)
    value = getattr(p, head)
    if sub is None:
        return wire_value(value)
    if isinstance(value, BaseModel):
        value = value.model_dump(mode="json")
    if not isinstance(value, Mapping):
        raise ParamError(f"{service}: parameter {head!r} is not a mapping, so {name} does not exist")
    if sub not in value:
        raise ParamError(f"{service}: {head!r} has no entry {sub!r} (entries: {', '.join(map(str, value)) or 'none'})")
    return wire_value(value[sub])


LOWER_ONLY = "lower_only"


def lower_only(Params: type[BaseModel], head: str) -> bool:
    """Can parameter ``head`` only be lowered at run time (its field's ``run_time`` is ``lower_only``)?"""
    extra = Params.model_fields[head].json_schema_extra
    return isinstance(extra, dict) and extra.get("run_time") == LOWER_ONLY


def _as_plain(value: Any) -> Any:
    return value.model_dump() if isinstance(value, BaseModel) else value


def check_lower_only(service: str, head: str, new: Any, start: Any) -> None:
    """Refuse (:class:`ParamError`) a run-time value of a lower-only parameter
    that is above its start value: a higher number, or a mapping with a new
    entry or an entry above its start value."""
    new, start = _as_plain(new), _as_plain(start)
    why = f"{head} can only be lowered at run time, never above its start value"
    if isinstance(new, Mapping) and isinstance(start, Mapping):
        for k, v in new.items():
            if k not in start:
                known = ", ".join(map(str, start)) or "none"
                raise ParamError(f"{service}: {head}.{k} refused: {k!r} is not an entry at start ({known}); "
                                 f"no entry can be added: {why}")
            if _above(v, start[k]):
                raise ParamError(f"{service}: {head}.{k} = {v!r} refused: above its start value {start[k]!r}; {why}")
        return
    if _above(new, start):
        raise ParamError(f"{service}: {head} = {new!r} refused: above its start value {start!r}; {why}")


def _above(v: Any, start: Any) -> bool:
    if isinstance(v, bool) or isinstance(start, bool):
        return bool(v) and not bool(start)
    if isinstance(v, (int, float)) and isinstance(start, (int, float)):
        return v > start + 1e-12
    return v != start  # not a number: only the start value itself


def set_param(p: BaseModel, service: str, name: str, value: Any, start: BaseModel | None = None) -> str:
    """Validate and assign; returns the top-level parameter changed.  A value
    the model refuses raises :class:`ParamError` and changes nothing; so does
    one above its ``start`` value for a lower-only parameter (:func:`lower_only`).

    A string value is first tried as JSON (so ``"0.5"`` or ``'{"a": 1}'``
    work for a number or a mapping), then as the string itself."""
    if name == "*":
        raise ParamError(f"{service}: '*' can only be read")
    head, sub = _check_name(type(p), service, name)
    candidates = [value]
    if isinstance(value, str):
        parsed = parse_value(value)
        if not (isinstance(parsed, str) and parsed == value):
            candidates.insert(0, parsed)
    first: ParamError | None = None
    for cand in candidates:
        new = cand if sub is None else _with_entry(getattr(p, head), head, sub, cand, service)
        trial = p.model_copy(deep=True)  # validate on a copy: a refused value never touches p
        try:
            setattr(trial, head, new)
        except ValidationError as e:
            first = first or ParamError(f"{service}: bad value for parameter {name!r}: {_reason(e)}")
            continue
        if start is not None and lower_only(type(p), head):
            check_lower_only(service, head, getattr(trial, head), getattr(start, head))
        setattr(p, head, new)
        return head
    assert first is not None
    raise first


def handle_request(service, req) -> tuple[dict[str, Any], str | None]:
    """Answer a ParamRequest for ``service``: the ParamReply's fields and the
    parameter that changed (None if nothing did)."""
    base = dict(request_seq=req.seq, requester=req.sender, name=req.name)
    start = service.__dict__.get("_start_params")
    if start is None:  # the first request: the parameters are still the start ones
        start = service.__dict__["_start_params"] = service.p.model_copy(deep=True)
    try:
        if req.op == "get":
            return dict(base, value=get_param(service.p, req.service, req.name), ok=True), None
        changed = set_param(service.p, req.service, req.name, req.value, start=start)
        return dict(base, value=get_param(service.p, req.service, req.name), ok=True), changed
    except ParamError as e:
        return dict(base, ok=False, error=str(e)), None
