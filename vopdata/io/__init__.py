"""Reading and writing vopdata shards and dataset folders.

The names below are imported on first use (:mod:`vopdata.lazy`), so that a verb's parser and
``vopdata --help`` do not load the MCAP/zstd stack behind :mod:`vopdata.io.shard`.
"""

from typing import TYPE_CHECKING

from vopdata.lazy import lazy_face

__all__ = [
    "GeneratorInfo",
    "ShardWriter",
    "decode_shard",
    "history_indices",
    "list_shards",
    "load_samples",
    "load_shard",
    "open_raw",
    "read_manifest",
    "shard_name",
    "write_manifest",
]
__getattr__, __dir__ = lazy_face(__name__, __file__)

if TYPE_CHECKING:
    from vopdata.io.dataset import list_shards, read_manifest, write_manifest
    from vopdata.io.reader import decode_shard, history_indices, load_samples, load_shard
    from vopdata.io.shard import GeneratorInfo, ShardWriter, open_raw, shard_name
