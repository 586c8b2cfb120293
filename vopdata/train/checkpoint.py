"""Checkpoints: plain dicts of tensors and JSON-able values, loadable with ``weights_only=True``.

Keys of a checkpoint (``CHECKPOINT_FORMAT`` = "vopdata.vopnet", ``format_version`` 1):

* ``model_config`` (dict, the model's config) and ``model_state`` (state dict);
* ``optimizer_state`` (AdamW state dict);
* ``train_config`` (the resolved :class:`~vopdata.train.config.TrainConfig` as a dict);
* ``schema_version`` (str) and ``label_config`` (the trained-on :class:`LabelMeta` as a dict);
* ``metrics`` (the latest validation metrics) and ``best`` (the best ones so far);
* ``step``, ``epoch``, ``samples_seen``, ``elapsed_s``;
* ``rng`` (torch CPU/CUDA generator states, python ``random`` and numpy's legacy state) of rank
  0, and ``rng_per_rank`` (the same for every rank, in rank order; one entry without DDP);
* ``data`` (the shard split), ``world_size`` and ``git_commit`` (str, or None outside git).

Writes are atomic (temp file, then rename), so a run killed mid-save keeps its previous
``last.pt``. Reading is :func:`vopdata.models.read_checkpoint`, the one reader, which checks
``format`` too.
"""

from __future__ import annotations

import io
import random
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vopdata.models import CHECKPOINT_FORMAT, CHECKPOINT_VERSION

__all__ = [
    "save_checkpoint",
    "rng_state",
    "set_rng_state",
    "git_commit",
]


def save_checkpoint(path: str | Path, ckpt: dict[str, Any]) -> Path:
    """Write ``ckpt`` to ``path`` atomically and return the path."""
    from vopdata.io.outputs import write_bytes_atomic

    body = {"format": CHECKPOINT_FORMAT, "format_version": CHECKPOINT_VERSION, **ckpt}
    # Serialised in memory, then written by Python: torch's own file writer turns a full disk
    # into an opaque RuntimeError, where this gives one line naming the checkpoint.
    buf = io.BytesIO()
    torch.save(body, buf)
    return write_bytes_atomic(path, buf.getvalue())


def rng_state() -> dict[str, Any]:
    """Every global RNG state, in types ``weights_only`` loading accepts."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "python": random.getstate(),
        "numpy": {
            "kind": kind,
            "keys": torch.from_numpy(np.asarray(keys, dtype=np.int64)),
            "pos": int(pos),
            "has_gauss": int(has_gauss),
            "cached": float(cached),
        },
    }
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _to_tuple(x):
    # weights_only loading may hand tuples back as lists; random.setstate wants tuples.
    return tuple(_to_tuple(v) for v in x) if isinstance(x, (list, tuple)) else x


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` captured (missing parts are left alone)."""
    if "torch" in state:
        torch.set_rng_state(state["torch"].cpu())
    if "python" in state:
        random.setstate(_to_tuple(state["python"]))
    if "numpy" in state:
        n = state["numpy"]
        keys = n["keys"].numpy().astype(np.uint32)
        np.random.set_state((n["kind"], keys, n["pos"], n["has_gauss"], n["cached"]))
    if "cuda" in state and torch.cuda.is_available():
        cuda = state["cuda"]
        if len(cuda) == torch.cuda.device_count():
            torch.cuda.set_rng_state_all([s.cpu() for s in cuda])


def git_commit(where: str | Path | None = None) -> str | None:
    """The HEAD commit of the git checkout holding ``where`` (default: this package), or None."""
    where = Path(where) if where is not None else Path(__file__).resolve().parent
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"],
            cwd=where,
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None
    commit = out.stdout.strip()
    return commit if out.returncode == 0 and len(commit) == 40 else None
