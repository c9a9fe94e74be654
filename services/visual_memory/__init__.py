"""The Visual Memory (paper section 4.2.1); the service is in :mod:`.service`, its items and bump geometry in :mod:`.items`."""
from services.visual_memory.items import Item  # noqa: F401
from services.visual_memory.service import VisualMemory, VisualMemoryParams  # noqa: F401
