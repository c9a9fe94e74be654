"""The Rescuer (paper section 5.4); the service is in :mod:`.service`."""
from services.rescuer.service import NONEXISTENT, Rescuer, RescuerParams  # noqa: F401
