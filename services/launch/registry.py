"""Names of the services and where their logic lives (imported lazily, so a
process loads only what its service uses: no OpenCV in an agent)."""
from __future__ import annotations

import importlib

from services.runtime.errors import QnavError
from services.runtime.service import Service


class UnknownService(QnavError, KeyError):
    """A service name the registry does not know."""

    def __str__(self) -> str:  # KeyError would quote the message
        return self.args[0]

SERVICES: dict[str, str] = {
    "coordinator": "services.coordinator.service:Coordinator",
    "communicator": "services.communicator.service:Communicator",
    "pilot": "services.pilot.service:Pilot",
    "vision": "services.vision.service:Vision",
    "visual_memory": "services.visual_memory.service:VisualMemory",
    "target_tracker": "services.target_tracker.service:TargetTracker",
    "map_manager": "services.map_manager.service:MapManager",
    "risk_manager": "services.risk_manager.service:RiskManager",
    "rescuer": "services.rescuer.service:Rescuer",
    "body_head": "services.body_head.service:BodyHead",
}

# the services a trial runs, in the order they are started
DEFAULT_SERVICES: tuple[str, ...] = (
    "coordinator", "communicator", "pilot", "vision", "visual_memory", "map_manager", "target_tracker",
    "risk_manager", "rescuer",
)

# services a trial starts only when asked: when its parameters name them
# (``body_head: {}``), or when the robot needs them (a fixed camera)
OPTIONAL_SERVICES: tuple[str, ...] = ("body_head",)


def trial_services(params: dict, fixed_head: bool = False) -> tuple[tuple[str, ...], dict]:
    """The services of a trial with parameters ``params`` and those
    parameters as the services need them.  The default services, then each
    optional one the parameters name; ``fixed_head`` (a robot without a
    pan/tilt head) adds the body-as-head executor.  With the executor, the
    Coordinator's caps (its defaults unless the parameters give them) take
    its bids at its ``bid_max`` unless they name it."""
    names = list(DEFAULT_SERVICES) + [s for s in OPTIONAL_SERVICES if s in params]
    if fixed_head and "body_head" not in names:
        names.append("body_head")
    if "body_head" not in names:
        return DEFAULT_SERVICES, params
    params = {k: dict(v) for k, v in params.items()}
    head = load("body_head").Params(**params.get("body_head", {}))
    coord = params.setdefault("coordinator", {})
    caps = dict(coord.get("caps") or load("coordinator").Params().caps)
    caps.setdefault("body_head", head.bid_max)
    coord["caps"] = caps
    return tuple(names), params


def load(name: str) -> type[Service]:
    try:
        spec = SERVICES[name]
    except KeyError:
        raise UnknownService(f"unknown service {name!r}; known: {', '.join(sorted(SERVICES))}") from None
    mod, _, cls = spec.partition(":")
    return getattr(importlib.import_module(mod), cls)
