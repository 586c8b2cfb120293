"""The evaluate stage: metrics of a model (or a geometric baseline) on labelled shards.

:func:`evaluate` is the core (:mod:`vopdata.evaluate.core`), :mod:`vopdata.evaluate.baselines`
the baselines it compares with, :mod:`vopdata.evaluate.cli` the ``vopdata eval`` verb.

The names are imported on first use (:mod:`vopdata.lazy`): ``vopdata eval``'s parser loads
none of the core.
"""

from typing import TYPE_CHECKING

from vopdata.lazy import lazy_face

__all__ = [
    "BASELINES",
    "DISTANCE_BINS",
    "MOVING_SPEED",
    "evaluate",
    "evaluate_predictions",
    "format_report",
    "sample_context",
]
__getattr__, __dir__ = lazy_face(__name__, __file__)

if TYPE_CHECKING:
    from vopdata.evaluate.core import (
        BASELINES,
        DISTANCE_BINS,
        MOVING_SPEED,
        evaluate,
        evaluate_predictions,
        format_report,
        sample_context,
    )
