"""Safe-velocity labels: the exact VO safe region per direction (Algorithm 1) and its metrics.

>>> from vopdata.labels import LabelConfig, Circle, safe_velocity_region
>>> region = safe_velocity_region((0.0, 0.0, 0.0), [Circle(2.0, 0.0, 0.5)], LabelConfig())
>>> region.shape
(360, 2)
"""

from vopdata.labels.config import BOX_MODELS, LabelConfig
from vopdata.labels.region import (
    direction_angles,
    labels_from_records,
    safe_velocity_region,
    safe_velocity_regions,
)
from vopdata.labels.shapes import Box, Circle, Polygon, Segment

__all__ = [
    "BOX_MODELS",
    "LabelConfig",
    "Circle",
    "Box",
    "Segment",
    "Polygon",
    "safe_velocity_region",
    "safe_velocity_regions",
    "labels_from_records",
    "direction_angles",
]
