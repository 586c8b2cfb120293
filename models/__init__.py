"""Models of vopdata (imported as ``vopdata.models``): VOP-Net, its variants (:data:`MODELS`)
and the checkpoint loader.

:mod:`vopdata.models.runtime` (devices, AMP, batched prediction, one loader for checkpoints and
exports, :func:`~vopdata.models.runtime.load_exported`) is imported on its own. The models read
exports; :mod:`vopdata.export` only writes them (it imports this package, never the reverse).
"""

from .checkpoint import (
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    REQUIRED_CHECKPOINT_KEYS,
    load_model_from_checkpoint,
    read_checkpoint,
)
from .registry import DEFAULT_MODEL, MODELS, build_named, model_name_of, model_spec, rebuild
from .static_prior import StaticPriorConfig, StaticPriorVOPNet, static_prior, vopnet_static
from .vopnet import (
    DEFAULT_ARCH,
    ConvBNAct,
    InvertedResidual,
    OrthogonalAttention,
    VOPNet,
    VOPNetConfig,
    preprocess_scans,
    vopnet,
    warp_scans_to_current,
)

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "DEFAULT_ARCH",
    "DEFAULT_MODEL",
    "MODELS",
    "REQUIRED_CHECKPOINT_KEYS",
    "StaticPriorConfig",
    "StaticPriorVOPNet",
    "build_named",
    "ConvBNAct",
    "InvertedResidual",
    "OrthogonalAttention",
    "VOPNet",
    "VOPNetConfig",
    "load_model_from_checkpoint",
    "model_name_of",
    "model_spec",
    "preprocess_scans",
    "read_checkpoint",
    "rebuild",
    "static_prior",
    "vopnet",
    "vopnet_static",
    "warp_scans_to_current",
]
