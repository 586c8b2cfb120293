"""The export stage: a trained VOP-Net as TorchScript (and a ``torch.export`` program).

The core is :mod:`vopdata.export.core`; ``vopdata export`` is :mod:`vopdata.export.cli`.

The names are imported on first use (:mod:`vopdata.lazy`): ``vopdata export``'s parser
imports no torch. Loading an export is :func:`vopdata.models.runtime.load_exported`: this
stage only writes.
"""

from typing import TYPE_CHECKING

from vopdata.lazy import lazy_face

__all__ = [
    "EXPORT_FORMATS",
    "EXPORT_SCHEMA",
    "METADATA_FILE",
    "build_metadata",
    "export_checkpoint",
    "export_model",
    "fold_batchnorm",
]
__getattr__, __dir__ = lazy_face(__name__, __file__)

if TYPE_CHECKING:
    from vopdata.export.core import (
        EXPORT_FORMATS,
        EXPORT_SCHEMA,
        METADATA_FILE,
        build_metadata,
        export_checkpoint,
        export_model,
        fold_batchnorm,
    )
