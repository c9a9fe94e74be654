"""The ROS 2 base bridge (issue 16): :mod:`.service` (the plain class), :mod:`.runtime` (the process)."""
from services.ros2_bridge.service import BridgeParams, Ros2Bridge  # noqa: F401
