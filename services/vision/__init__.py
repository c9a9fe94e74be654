"""The Vision system (paper section 6.2) as pure functions: find bar-coded
labels in grayscale frames and turn them into fuzzy egocentric sightings.
No transport here; the Vision service wraps these."""
from services.vision.detector import (  # noqa: F401
    Confirmer, Detection, DetectorParams, RangeParams, Sighting, bearing, detect, label_distance, locate, pixel_ray,
    sighting, sightings,
)
