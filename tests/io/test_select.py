"""Dataset selection (``vopdata.io.select``): torch-free, split by the manifest's per-shard
``group``, old manifests (the sim collector's ``chain_shards``) read into the same groups, and
``vopdata eval baseline:static`` run through its command line without importing torch."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from train.vopsynth import write_dataset

from vopdata.errors import ConfigError, DatasetError
from vopdata.io import load_samples, read_manifest, write_manifest
from vopdata.io.dataset import update_manifest_entry
from vopdata.io.select import (
    choose_label_set,
    expand_paths,
    labelled_rows,
    select_shards,
    shard_groups,
    split_shards,
)

ROOT = Path(__file__).resolve().parents[2]


def _python(code: str, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code), *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)  # fmt: skip


@pytest.fixture(scope="module")
def chained(tmp_path_factory) -> Path:
    """6 shards in 3 chains of 2, each shard's manifest entry naming its chain as ``group``."""
    ds = tmp_path_factory.mktemp("select") / "ds"
    return write_dataset(ds, shards=6, envs=2, steps=10, unlabelled_every=4, chain_shards=2)


def test_groups_come_from_the_manifest_and_keep_chains_on_one_side(chained):
    entries = read_manifest(chained)["shards"]
    assert [e["group"] for e in entries] == ["chain0", "chain0", "chain1", "chain1", "chain2",
                                             "chain2"]  # fmt: skip
    shards = expand_paths([chained])
    groups = shard_groups(shards)
    assert groups[0] == groups[1] != groups[2] == groups[3] != groups[4] == groups[5]
    for seed in range(5):
        split = select_shards([chained], val_fraction=0.3, seed=seed)
        assert split == split_shards(shards, val_fraction=0.3, seed=seed, groups=groups)
        assert (
            len(split.val) == 2
            and groups[shards.index(split.val[0])] == groups[shards.index(split.val[1])]
        )
    # A shard outside any folder group is its own group.
    assert shard_groups([str(chained / "nowhere" / "shard-00000.mcap")]) == [
        str(chained / "nowhere" / "shard-00000.mcap")
    ]


def test_an_old_manifest_without_groups_selects_the_same_groups(chained, tmp_path):
    # Fabricate the manifest as written before the per-shard group: the sim collector's
    # chain_shards in the generator config is all it says about chains.
    old = tmp_path / "old"
    old.mkdir()
    for f in sorted(chained.glob("*.mcap")):
        (old / f.name).write_bytes(f.read_bytes())
    manifest = read_manifest(chained)
    for e in manifest["shards"]:
        del e["group"]
    assert manifest["generator"]["config"]["chain_shards"] == 2
    (old / "manifest.json").write_text(json.dumps(manifest))
    new_groups = [g.rpartition("#")[2] for g in shard_groups(expand_paths([chained]))]
    old_groups = [g.rpartition("#")[2] for g in shard_groups(expand_paths([old]))]
    assert old_groups == new_groups == ["chain0", "chain0", "chain1", "chain1", "chain2", "chain2"]
    for seed in range(5):
        a = select_shards([chained], val_fraction=0.3, seed=seed)
        b = select_shards([old], val_fraction=0.3, seed=seed)
        assert [Path(s).name for s in a.val] == [Path(s).name for s in b.val]


def test_rewriting_the_manifest_keeps_each_shards_group(chained, tmp_path):
    ds = write_dataset(tmp_path / "ds", shards=4, envs=1, steps=4, chain_shards=2)
    update_manifest_entry(ds / "shard-00001.mcap")  # what `vopdata label` does per shard
    write_manifest(ds)  # ... and at its end
    assert [e["group"] for e in read_manifest(ds)["shards"]] == ["chain0", "chain0", "chain1",
                                                                  "chain1"]  # fmt: skip
    # Without chains, no entry has a group and every shard is its own.
    flat = write_dataset(tmp_path / "flat", shards=3, envs=1, steps=4)
    assert all("group" not in e for e in read_manifest(flat)["shards"])
    assert shard_groups(expand_paths([flat])) == expand_paths([flat])


def test_labelled_rows_and_the_label_set_choice(chained):
    arr = load_samples(expand_paths([chained]), history=2)
    lid = choose_label_set(arr, None)
    rows, dropped = labelled_rows(arr, lid)
    nan = np.isnan(arr.labels[lid]).any(axis=(1, 2))
    assert dropped == int(nan.sum()) > 0 and rows.dtype == np.int64
    assert rows.tolist() == np.flatnonzero(~nan).tolist()
    with pytest.raises(DatasetError, match="has no label set 'nope'"):
        choose_label_set(arr, "nope")
    with pytest.raises(ConfigError, match="pass --val"):
        split_shards(expand_paths([chained])[:2], groups=shard_groups(expand_paths([chained]))[:2])


def test_selection_imports_no_torch():
    got = _python("""
        import sys
        import vopdata.io.select as s
        import vopdata.train.cli
        assert callable(s.select_shards)
        print(sorted(m for m in ("torch", "vopdata.train.loop", "vopdata.train.stream")
                     if m in sys.modules))
    """)
    assert got.returncode == 0, got.stderr
    assert got.stdout.strip() == "[]"


def test_eval_baseline_static_through_its_command_line_imports_no_torch(chained):
    # Through `vopdata`'s own entry point, as a user runs it.
    got = _python(
        """
        import json, sys
        from vopdata import cli
        rc = cli.main(["eval", "baseline:static", sys.argv[1], "--json"])
        loaded = [m for m in sys.modules if m == "torch" or m.startswith("torch.")]
        print(json.dumps({"rc": rc, "torch": loaded}))
        """,
        str(chained),
    )
    assert got.returncode == 0, got.stderr
    *report, last = got.stdout.strip().splitlines()
    assert json.loads(last) == {"rc": 0, "torch": []}
    result = json.loads(report[-1])
    assert result["model"] == "baseline:static" and result["samples"] > 0
    assert result["shards"] == 6 and result["dropped_unlabelled"] > 0
