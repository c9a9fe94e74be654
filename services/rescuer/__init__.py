"""The Rescuer (paper section 5.4); the service is in :mod:`.service`, its states in :mod:`.states`."""
from services.rescuer.service import Rescuer, RescuerParams  # noqa: F401
from services.rescuer.states import NONEXISTENT, ScanReason, State  # noqa: F401
