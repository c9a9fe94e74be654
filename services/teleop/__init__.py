"""Teleoperation, a robot-level override; the service is in :mod:`.service`."""
from services.teleop.service import ALIASES, HELP, Teleop, TeleopParams  # noqa: F401
