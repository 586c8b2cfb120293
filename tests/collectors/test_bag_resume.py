"""``vopdata collect bag`` resumes after a kill and gives the same bytes for the same input."""

from __future__ import annotations

import hashlib

from vopdata.cli import main as vopdata_main
from vopdata.collectors.bag.testing import write_synth_bag


def _digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.iterdir()) if p.is_file()}  # fmt: skip


def test_same_input_same_bytes_and_resume_after_a_kill(tmp_path, capsys):
    a = write_synth_bag(tmp_path / "a.bag", seconds=2.0)
    b = write_synth_bag(tmp_path / "b.bag", seconds=1.5, t0_ns=1_800_000_000_000_000_000)
    args = [str(a.path), str(b.path), "--shard-samples", "8"]
    ref, again = tmp_path / "ref", tmp_path / "again"
    assert vopdata_main(["collect", "bag", *args, "--out", str(ref), "--quiet"]) == 0
    assert vopdata_main(["collect", "bag", *args, "--out", str(again), "--quiet"]) == 0
    want = _digest(ref)
    assert len(want) == 6 and _digest(again) == want  # 3 + 2 shards and the manifest
    # A run killed while writing b's second shard: b's first shard and no manifest survive,
    # with the temp file of the shard being written.
    (again / "shard-00004.mcap").unlink()
    (again / "manifest.json").unlink()
    (again / "shard-00004.mcap.tmp4242").write_bytes(b"partial")
    kept = (again / "shard-00000.mcap").stat().st_mtime_ns
    capsys.readouterr()
    assert vopdata_main(["collect", "bag", *args, "--out", str(again)]) == 0
    assert "(1 bags kept from an earlier run)" in capsys.readouterr().out
    assert _digest(again) == want
    assert (again / "shard-00000.mcap").stat().st_mtime_ns == kept  # not rewritten
    # Another config converts everything again.
    assert vopdata_main(["collect", "bag", *args, "--out", str(again), "--beams", "180"]) == 0
    assert "kept from an earlier run" not in capsys.readouterr().out
    assert _digest(again)["shard-00000.mcap"] != want["shard-00000.mcap"]
