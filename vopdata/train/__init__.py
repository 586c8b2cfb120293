"""Training VOP-Net: config, batch pipeline, loop, checkpoints, DDP and the CLI.

>>> from vopdata.io.select import select_shards
>>> from vopdata.train import TrainConfig, train
>>> split = select_shards(["data/"], fraction=0.5, seed=0)            # doctest: +SKIP
>>> result = train(TrainConfig(max_steps=500), split, "runs/half")    # doctest: +SKIP

``vopdata train`` and ``train_vopnet.py`` run exactly this (see :mod:`vopdata.train.cli`).
The names below are imported on first use, so that ``vopdata.train.cli`` (and with it every
``vopdata`` command line) registers its flags without importing torch.
"""

from __future__ import annotations

import importlib
from typing import Any

# name -> the module that defines (or re-exports) it
_WHERE = {
    "save_checkpoint": "vopdata.train.checkpoint",
    "TrainConfig": "vopdata.train.config",
    "load_config_file": "vopdata.train.config",
    "resolve_config": "vopdata.train.config",
    "BatchPlan": "vopdata.train.data",
    "TrainArrays": "vopdata.models.inputs",
    "make_train_arrays": "vopdata.models.inputs",
    "ShardSplit": "vopdata.io.select",
    "choose_label_set": "vopdata.io.select",
    "expand_paths": "vopdata.io.select",
    "split_shards": "vopdata.io.select",
    "TrainResult": "vopdata.train.loop",
    "learning_rate": "vopdata.train.loop",
    "train": "vopdata.train.loop",
}

__all__ = [
    "BatchPlan",
    "ShardSplit",
    "TrainArrays",
    "TrainConfig",
    "TrainResult",
    "choose_label_set",
    "expand_paths",
    "learning_rate",
    "load_config_file",
    "make_train_arrays",
    "resolve_config",
    "save_checkpoint",
    "split_shards",
    "train",
]


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'vopdata.train' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
