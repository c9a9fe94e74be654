"""The Risk Manager (paper section 5.3); the service is in :mod:`.service`."""
from services.core.robot import PAN_LIMIT  # noqa: F401
from services.risk_manager.service import RiskManager, RiskManagerParams, risk  # noqa: F401
