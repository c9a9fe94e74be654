"""The Coordinator (robot-level arbitration); the service is in :mod:`.service`."""
from services.coordinator.service import ArbitrationService, Coordinator, CoordinatorParams  # noqa: F401
