"""The Communicator (navigation-level arbitration); the service is in :mod:`.service`."""
from services.communicator.service import Communicator, CommunicatorParams  # noqa: F401
