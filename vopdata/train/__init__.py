"""Training VOP-Net: config, batch pipeline, loop, checkpoints, DDP and the CLI.

>>> from vopdata.io.select import select_shards
>>> from vopdata.train import TrainConfig, train
>>> split = select_shards(["data/"], fraction=0.5, seed=0)            # doctest: +SKIP
>>> result = train(TrainConfig(max_steps=500), split, "runs/half")    # doctest: +SKIP

``vopdata train`` and ``train_vopnet.py`` run exactly this (see :mod:`vopdata.train.cli`).
The names are imported on first use (:mod:`vopdata.lazy`), so that ``vopdata.train.cli`` (and
with it every ``vopdata`` command line) registers its flags without importing torch.
"""

from typing import TYPE_CHECKING

from vopdata.lazy import lazy_face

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
__getattr__, __dir__ = lazy_face(__name__, __file__)

if TYPE_CHECKING:
    from vopdata.io.select import ShardSplit, choose_label_set, expand_paths, split_shards
    from vopdata.models.inputs import TrainArrays, make_train_arrays
    from vopdata.train.checkpoint import save_checkpoint
    from vopdata.train.config import TrainConfig, load_config_file, resolve_config
    from vopdata.train.data import BatchPlan
    from vopdata.train.loop import TrainResult, learning_rate, train
