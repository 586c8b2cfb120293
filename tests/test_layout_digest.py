"""Byte-identity of the pipeline: a seeded sim collection, its labels and a short CPU training.

The expected digests pin what collect -> label -> train writes, so that a refactor which only
moves modules (the package-layout move) can be shown not to change any output. They must not
change in such a refactor; a change that is *meant* to alter outputs updates them and says so.

The recipe is copied into the temporary folder and passed as the relative path
``training.yaml``: the resolved recipe's ``source`` (recorded in every shard and in the
manifest) would otherwise be the absolute path of the checkout's ``datasets/training.yaml``,
and the digests would depend on where the checkout lives and where the recipes sit.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mujoco")
torch = pytest.importorskip("torch")

# Computed at commit 76d8afe4dbaa7158a3f13d7797bb78ce06fe1113, before the package-layout move;
# they must not change. The collection digest was re-pinned once, deliberately, for schema 1.2.0:
# the shards and the manifest record the schema version string, and that string is the only
# change (the label digest, which does not hold it, is the 76d8afe value). The model digest was
# re-pinned once, at 0d1297d with no code change, when training moved into a child with
# portable numerics (PORTABLE_NUMERICS): the old value was the kernels of the machine it was
# computed on (an AMD EPYC with AVX2 here trains 0d1297d to f12c01ad..., not to ab6819ce...).
# The collection digest was re-pinned again, deliberately, for schema 1.3.0 (issue 28): every
# Obstacle message carries object_id (4 more bytes per obstacle, and the new Obstacle.msg text
# embedded in every shard), and the manifest gives each shard its chain as "group" (issue 25);
# the labels and the weights, which hold neither, keep their values.
COLLECTION_SHA256 = "818c1abe43be61f24d8edc2eee0ef3aadc072a9d18ab3f857d9a437bbce592ef"
LABELS_SHA256 = "c7fe82acd65d11320a16e82364134a02d0bb962f6d3a3f2afc33fc18ad757a4c"
MODEL_SHA256 = "add2b132e4f43efb86ddf8427e0c0aae9a681f554d2ef74d792ec320ba720c60"


# The tiny VOP-Net of the trainer tests: 20 CPU steps take about a second.
def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _collection_files(data: Path) -> list[Path]:
    """The collection's outputs that are pinned: the shards, the manifest and the sim stats."""
    return sorted(data.glob("*.mcap")) + [data / "manifest.json", data / "sim_stats.json"]


def collection_digest(data: Path) -> str:
    """One sha256 over the names and sha256s of the collection's output files, in name order."""
    h = hashlib.sha256()
    for f in _collection_files(data):
        h.update(f"{f.name}\0{_sha256(f.read_bytes())}\n".encode())
    return h.hexdigest()


def labels_digest(data: Path) -> str:
    """One sha256 over every label set read back from the shards (id, dtype, shape, bytes)."""
    import numpy as np

    from vopdata.io import load_samples

    arrays = load_samples(data, history=5, cache=False)  # decode the shards, not a cache
    h = hashlib.sha256()
    for key in sorted(arrays.labels):
        a = np.ascontiguousarray(arrays.labels[key])
        h.update(f"{key}\0{a.dtype.str}\0{a.shape}\n".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def state_digest(state: dict) -> str:
    """One sha256 over a state_dict's tensors (sorted keys; key, dtype, shape, bytes)."""
    h = hashlib.sha256()
    for key in sorted(state):
        t = state[key].detach().cpu().contiguous()
        h.update(f"{key}\0{t.dtype}\0{tuple(t.shape)}\n".encode())
        h.update(t.numpy().tobytes())
    return h.hexdigest()


# The CPU's instruction set decides which MKL, oneDNN and ATen kernels run, and so the last bits
# of the weights: an AVX-512 machine and an AVX2 one train to different bytes from the same data.
# The child pins the kernels to the baseline x86-64 paths (and one thread), so the digest is a
# property of the code, not of the machine CI happens to run on.
PORTABLE_NUMERICS = {
    "ATEN_CPU_CAPABILITY": "default",
    "MKL_CBWR": "COMPATIBLE",
    "ONEDNN_MAX_CPU_ISA": "SSE41",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
}

_TRAIN_CHILD = """
import sys
from pathlib import Path
sys.path.insert(0, sys.argv[3])
from train.vopsynth import tiny_config
from vopdata.train import expand_paths, split_shards, train
data, run = Path(sys.argv[1]), Path(sys.argv[2])
# The 2 shards are one chain, so the split names the validation shard explicitly.
shards = expand_paths([data])
split = split_shards(shards[:1], val=shards[1:], seed=0)
# The trainer tests' tiny model, on one thread.
config = tiny_config(max_steps=20, warmup_steps=5, eval_every=20, ckpt_every=20, log_every=20)
assert train(config, split, run, verbose=False).step == 20
"""


def _train_portably(root: Path, data: Path) -> None:
    """Trains the tiny model for 20 steps on ``data`` in a child with portable numerics."""
    env = {**os.environ, **PORTABLE_NUMERICS}
    tests = Path(__file__).resolve().parent
    subprocess.run(
        [sys.executable, "-c", _TRAIN_CHILD, str(data), str(root / "run"), str(tests)],
        env=env,
        check=True,
        timeout=600,
    )


@pytest.fixture(scope="module")
def pipeline(tmp_path_factory) -> dict[str, Path]:
    """Collect, label and train once for the module; returns the data and run folders."""
    from vopdata.collectors.sim.collect import CollectConfig, collect
    from vopdata.collectors.sim.scenario import resolve_scenario

    root = tmp_path_factory.mktemp("layout_digest")
    # A relative recipe path keeps absolute paths out of the shards (see the module docstring).
    shutil.copyfile(resolve_scenario("training"), root / "training.yaml")
    data = root / "data"
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        collect(
            CollectConfig(
                scenario="training.yaml",
                out="data",
                shards=2,
                envs=4,
                steps=30,
                seed=0,
                workers=1,
                label=True,
                progress=False,
            )
        )

    _train_portably(root, data)
    return {"data": data, "run": root / "run"}


def test_collection_bytes_are_unchanged(pipeline):
    data = pipeline["data"]
    got = collection_digest(data)
    files = {f.name: _sha256(f.read_bytes()) for f in _collection_files(data)}
    assert got == COLLECTION_SHA256, (
        f"sim collection (shards, manifest.json, sim_stats.json) changed: sha256 {got}, "
        f"expected {COLLECTION_SHA256}; per file: {files}"
    )


def test_labels_are_unchanged(pipeline):
    got = labels_digest(pipeline["data"])
    assert got == LABELS_SHA256, (
        f"labels read back with load_samples changed: sha256 {got}, expected {LABELS_SHA256}"
    )


def test_trained_weights_are_unchanged(pipeline):
    from vopdata.models import read_checkpoint

    got = state_digest(read_checkpoint(pipeline["run"] / "last.pt")["model_state"])
    assert got == MODEL_SHA256, (
        f"weights after 20 CPU training steps changed: sha256 {got}, expected {MODEL_SHA256}"
    )
