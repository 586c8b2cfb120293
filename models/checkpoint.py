"""The one checkpoint reader, and rebuilding a :class:`VOPNet` from a checkpoint.

A checkpoint (written by the trainer, :mod:`vopdata.train.checkpoint`) is a ``.pt`` file that
``torch.load(path, weights_only=True)`` reads into a dict with ``format`` =
:data:`CHECKPOINT_FORMAT`, ``format_version`` <= :data:`CHECKPOINT_VERSION` and at least
``model_config`` (a :meth:`VOPNetConfig.to_dict`), ``model_state`` (a state dict),
``train_config``, ``label_config``, ``schema_version``, ``metrics`` and ``step``.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch

from vopdata.errors import CheckpointError, ConfigError

from .vopnet import VOPNet

__all__ = [
    "CHECKPOINT_FORMAT",
    "CHECKPOINT_VERSION",
    "REQUIRED_CHECKPOINT_KEYS",
    "load_model_from_checkpoint",
    "read_checkpoint",
]

CHECKPOINT_FORMAT = "vopdata.vopnet"
CHECKPOINT_VERSION = 1

REQUIRED_CHECKPOINT_KEYS = (
    "model_config",
    "model_state",
    "train_config",
    "label_config",
    "schema_version",
    "metrics",
    "step",
)


def read_checkpoint(path: str | Path, map_location: Any = "cpu") -> dict[str, Any]:
    """``torch.load(path, weights_only=True)`` of a vopdata checkpoint, checked.

    Raises:
        CheckpointError: one line naming the file: missing, not a torch file, objects
            weights-only loading refuses, not a dict, not a vopdata checkpoint (``format``), a
            newer ``format_version``, or a required key missing.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as exc:  # torch.load raises many types on a bad file; all mean "unreadable"
        # torch's own message talks about its weights_only default, which misleads here.
        # A text or random file also fails inside the unpickler; only a torch.save archive (a
        # zip) can hold objects that weights-only loading refuses.
        if (
            isinstance(exc, pickle.UnpicklingError)
            and "weights_only" in str(exc)
            and zipfile.is_zipfile(path)
        ):
            raise CheckpointError(
                f"{path}: holds objects that torch.load(weights_only=True) refuses to load; "
                "only checkpoints written by `vopdata train` are accepted"
            ) from exc
        raise CheckpointError(
            f"{path}: not a torch checkpoint ({type(exc).__name__}); pass RUN/best.pt or "
            "RUN/last.pt written by `vopdata train`"
        ) from exc
    if not isinstance(ckpt, dict):
        raise CheckpointError(f"{path}: expected a checkpoint dict, got {type(ckpt).__name__}")
    if ckpt.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(
            f"{path}: not a vopdata VOP-Net checkpoint (no format={CHECKPOINT_FORMAT!r}); pass "
            "RUN/best.pt or RUN/last.pt written by `vopdata train`"
        )
    if int(ckpt.get("format_version", 0)) > CHECKPOINT_VERSION:
        raise CheckpointError(
            f"{path}: checkpoint format {ckpt['format_version']} is newer than this vopdata's "
            f"{CHECKPOINT_VERSION}; upgrade vopdata"
        )
    missing = [k for k in REQUIRED_CHECKPOINT_KEYS if k not in ckpt]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks key(s) {', '.join(missing)}")
    return ckpt


def load_model_from_checkpoint(
    path: str | Path, *, map_location: str | torch.device = "cpu"
) -> tuple[VOPNet, dict[str, Any]]:
    """Loads a checkpoint and rebuilds its model, in eval mode.

    Args:
        path: the ``.pt`` checkpoint.
        map_location: device the tensors are loaded onto.

    Returns:
        ``(model, checkpoint_dict)``.

    Raises:
        CheckpointError: :func:`read_checkpoint` refuses the file, or its weights do not fit
            its model config. The message is one line naming the file.
    """
    path = Path(path)
    ckpt = read_checkpoint(path, map_location)
    from .registry import rebuild

    try:
        # A checkpoint without model_name predates it: the paper's vopnet.
        model = rebuild(ckpt.get("model_name"), dict(ckpt["model_config"]))
    except (ConfigError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: bad model_config: {exc}") from exc
    state = ckpt["model_state"]
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: model_state is {type(state).__name__}, not a state dict")
    # A DDP or torch.compile wrapper prefixes every key; strip it so such checkpoints load.
    for prefix in ("module.", "_orig_mod."):
        if state and all(k.startswith(prefix) for k in state):
            state = {k[len(prefix) :]: v for k, v in state.items()}
    try:
        model.load_state_dict(state, strict=True)
    except RuntimeError as exc:
        detail = " ".join(str(exc).split())
        raise CheckpointError(
            f"{path}: model_state does not match model_config ({detail[:300]})"
        ) from exc
    model.eval()
    return model.to(map_location), ckpt
