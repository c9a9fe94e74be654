"""The Pilot (motion, obstacle avoidance); the service is in :mod:`.service`, its geometry in :mod:`.avoid`."""
from services.pilot.service import Pilot, PilotParams  # noqa: F401
