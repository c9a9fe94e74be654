"""The Vision system (paper section 6.2): :mod:`.detector` finds bar-coded
labels in grayscale frames and turns them into fuzzy egocentric sightings
(pure functions, no transport); :mod:`.service` is the service that wraps them."""
from services.vision.detector import (  # noqa: F401
    Confirmer, Detection, DetectorParams, RangeParams, Sighting, bearing, detect, label_distance, locate, pixel_ray,
    sighting, sightings,
)
from services.vision.service import Vision, VisionParams  # noqa: F401
