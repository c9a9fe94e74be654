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
}

# the services a trial runs, in the order they are started
DEFAULT_SERVICES: tuple[str, ...] = (
    "coordinator", "communicator", "pilot", "vision", "visual_memory", "map_manager", "target_tracker",
    "risk_manager", "rescuer",
)


def load(name: str) -> type[Service]:
    try:
        spec = SERVICES[name]
    except KeyError:
        raise UnknownService(f"unknown service {name!r}; known: {', '.join(sorted(SERVICES))}") from None
    mod, _, cls = spec.partition(":")
    return getattr(importlib.import_module(mod), cls)
