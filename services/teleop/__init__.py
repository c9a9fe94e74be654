"""Teleoperation, a robot-level override; the service is in :mod:`.service`, the command lines in :mod:`.commands`."""
from services.teleop.commands import ALIASES, HELP  # noqa: F401
from services.teleop.service import Teleop, TeleopParams  # noqa: F401
