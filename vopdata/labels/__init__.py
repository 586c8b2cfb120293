"""Safe-velocity labels: the exact VO safe region per direction (Algorithm 1) and its metrics.

>>> from vopdata.labels import LabelConfig, Circle, safe_velocity_region
>>> region = safe_velocity_region((0.0, 0.0, 0.0), [Circle(2.0, 0.0, 0.5)], LabelConfig())
>>> region.shape
(360, 2)

The names are imported on first use (:mod:`vopdata.lazy`): ``vopdata label``'s parser and
``vopdata --help`` do not compile the numba kernels.
"""

from typing import TYPE_CHECKING

from vopdata.lazy import lazy_face

__all__ = [
    "BOX_MODELS",
    "Box",
    "Circle",
    "LabelConfig",
    "Polygon",
    "Segment",
    "direction_angles",
    "labels_from_records",
    "safe_velocity_region",
    "safe_velocity_regions",
]
__getattr__, __dir__ = lazy_face(__name__, __file__)

if TYPE_CHECKING:
    from vopdata.labels.config import BOX_MODELS, LabelConfig
    from vopdata.labels.region import (
        direction_angles,
        labels_from_records,
        safe_velocity_region,
        safe_velocity_regions,
    )
    from vopdata.labels.shapes import Box, Circle, Polygon, Segment
