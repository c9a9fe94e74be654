"""The Target Tracker (paper section 5.2); the service is in :mod:`.service`."""
from services.target_tracker.service import TargetTracker, TargetTrackerParams  # noqa: F401
