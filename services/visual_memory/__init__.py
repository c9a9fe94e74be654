"""The Visual Memory (paper section 4.2.1); the service is in :mod:`.service`."""
from services.visual_memory.service import Item, VisualMemory, VisualMemoryParams  # noqa: F401
