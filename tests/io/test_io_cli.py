"""`vopdata info` and `vopdata validate` through the real CLI entry point."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from synthetic import write_synthetic

from vopdata.cli import main
from vopdata.io import load_samples, shard_name
from vopdata.io.shard import ShardWriter
from vopdata.records import ScanGeometry
from vopdata.schema import SCHEMA_VERSION


def run_cli(capsys, *argv) -> tuple[int, str, str]:
    rc = main(list(argv))
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_info_json_and_text(capsys, synthetic_dataset):
    rc, out, _ = run_cli(capsys, "info", str(synthetic_dataset), "--json")
    info = json.loads(out)
    assert rc == 0
    assert (
        info["schema_version"] == str(SCHEMA_VERSION)
        and info["samples"] == 72
        and info["shards"] == 2
    )
    assert info["label_sets"] == [] and info["episodes"] == 18
    rc, out, _ = run_cli(capsys, "info", str(synthetic_dataset / shard_name(1)))
    assert rc == 0 and "samples         36" in out and "(no manifest)" in out


def test_info_without_manifest(capsys, synthetic_dataset):
    (synthetic_dataset / "manifest.json").unlink()
    rc, out, _ = run_cli(capsys, "info", str(synthetic_dataset), "--json")
    assert rc == 0 and json.loads(out)["samples"] == 72


def test_bad_paths_give_one_line_errors(capsys, tmp_path):
    rc, _, err = run_cli(capsys, "info", str(tmp_path / "nope"))
    assert rc == 2 and err.count("\n") == 1 and "no such file or folder" in err
    (tmp_path / "junk.mcap").write_bytes(b"not mcap at all")
    rc, _, err = run_cli(capsys, "info", str(tmp_path / "junk.mcap"))
    assert rc == 2 and "junk.mcap: not an MCAP file" in err and "Traceback" not in err


def test_validate_clean_and_problems(capsys, synthetic_dataset):
    rc, out, _ = run_cli(capsys, "validate", str(synthetic_dataset))
    assert rc == 0 and "valid" in out
    # A modified shard and a shard the manifest does not know.
    p = synthetic_dataset / shard_name(0)
    p.write_bytes(p.read_bytes()[:-200])
    write_synthetic(synthetic_dataset / "extra", shards=1)
    (synthetic_dataset / "extra" / shard_name(0)).rename(synthetic_dataset / "shard-00009.mcap")
    rc, out, _ = run_cli(capsys, "validate", str(synthetic_dataset))
    lines = out.strip().splitlines()
    assert rc == 1
    assert any("shard-00000.mcap: sha256 differs" in line for line in lines)
    assert any("shard-00009.mcap: not in manifest.json" in line for line in lines)
    assert any("shard-00000.mcap: damaged" in line for line in lines)


def test_validate_finds_nan_scans_and_time_and_episode_problems(capsys, tmp_path):
    from synthetic import synthetic_batch

    rng = np.random.default_rng(0)
    with ShardWriter(tmp_path / "bad.mcap", scenario="s", geometry=ScanGeometry(beams=8)) as w:
        b0 = synthetic_batch(rng, 0, 1, 8, 2, 5)
        b0.ranges[0, 3] = np.nan
        w.write_step(b0)
        w.write_step(synthetic_batch(rng, 3, 1, 8, 2, 5))
        w.write_step(synthetic_batch(rng, 2, 1, 8, 2, 5))  # time goes backwards; step 1 missing
    rc, out, _ = run_cli(capsys, "validate", str(tmp_path / "bad.mcap"))
    assert rc == 1
    assert "1 NaN scan ranges" in out
    assert "log time not increasing" in out
    assert "step gaps" in out


def test_validate_names_the_env_with_late_and_resumed_episodes(capsys, tmp_path):
    import dataclasses

    from synthetic import synthetic_batch

    rng = np.random.default_rng(0)
    # (episode ids, steps) of envs 0 and 1 at t = 0..4: env 0 starts episode 1 at step 2 and
    # then goes back to episode 0; env 1 is clean.
    plan = [([0, 1000], [0, 0]), ([0, 1000], [1, 1]), ([0, 1000], [2, 2]),
            ([1, 1001], [2, 0]), ([0, 1001], [3, 1])]  # fmt: skip
    with ShardWriter(tmp_path / "ep.mcap", scenario="s", geometry=ScanGeometry(beams=8)) as w:
        for t, (eps, steps) in enumerate(plan):
            b = synthetic_batch(rng, t, 2, 8, 2, 100)
            w.write_step(dataclasses.replace(b, episode_ids=np.array(eps), steps=np.array(steps)))
    rc, out, _ = run_cli(capsys, "validate", str(tmp_path / "ep.mcap"))
    lines = out.strip().splitlines()
    assert rc == 1
    assert "ep.mcap: env 0: an episode id resumes after another episode" in lines
    assert "ep.mcap: env 0: 2 episodes do not start at step 0" in lines
    assert not any("env 1" in line for line in lines)


def test_console_script_runs():
    out = subprocess.run([sys.executable, "-m", "vopdata.cli", "--help"],
                         capture_output=True, text=True, check=True)  # fmt: skip
    for cmd in ("info", "validate", "label"):
        assert cmd in out.stdout


def test_a_closed_pipe_ends_quietly(synthetic_dataset):
    """`vopdata info --json | head -c 100`: a reader that leaves early is no error."""
    import os

    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader is gone before the first write
    try:
        p = subprocess.run([sys.executable, "-m", "vopdata.cli", "info", "--json",
                            str(synthetic_dataset)], stdout=write_end, stderr=subprocess.PIPE,
                           text=True, timeout=120, check=False)  # fmt: skip
    finally:
        os.close(write_end)
    assert p.stderr == "" and p.returncode == 141


def test_top_level_help_describes_the_tool(capsys):
    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "safe velocity region" in out and "The ``vopdata``" not in out


def test_info_shows_the_cache_and_clears_it(capsys, synthetic_dataset, monkeypatch):
    load_samples(synthetic_dataset)  # fills the decoded-array cache
    rc, out, _ = run_cli(capsys, "info", str(synthetic_dataset), "--json")
    info = json.loads(out)
    assert rc == 0 and info["cache_bytes"] > 0
    assert info["cache_dirs"] == [str(synthetic_dataset / ".vopdata-cache")]
    rc, out, _ = run_cli(capsys, "info", str(synthetic_dataset))
    assert "cache " in out and "VOPDATA_CACHE=off" in out
    rc, out, _ = run_cli(capsys, "info", str(synthetic_dataset), "--clear-cache")
    assert rc == 0 and out.startswith("removed 2 cache entries")
    assert not list((synthetic_dataset / ".vopdata-cache").iterdir())
    monkeypatch.setenv("VOPDATA_CACHE", "off")  # reads decode, and write no cache
    load_samples(synthetic_dataset)
    assert not list((synthetic_dataset / ".vopdata-cache").iterdir())
    monkeypatch.setenv("VOPDATA_CACHE_DIR", str(synthetic_dataset.parent / "elsewhere"))
    monkeypatch.delenv("VOPDATA_CACHE")
    load_samples(synthetic_dataset)
    assert len(list((synthetic_dataset.parent / "elsewhere").iterdir())) == 2


def test_validate_checks_sample_counts_and_label_sets_against_the_manifest(
    capsys, synthetic_dataset
):
    man_path = synthetic_dataset / "manifest.json"
    man = json.loads(man_path.read_text())
    first, second = man["shards"][0], man["shards"][1]
    n0 = first["samples"]
    assert n0 > 0 and first["label_sets"] == second["label_sets"] == []
    first["samples"] = n0 + 5  # a stale count
    second["label_sets"] = ["0123abcd"]  # a label set the shard does not hold
    man_path.write_text(json.dumps(man))
    rc, out, _ = run_cli(capsys, "validate", str(synthetic_dataset))
    fix = "run `vopdata label` or re-collect to rebuild it"
    assert rc == 1
    assert out.strip().splitlines() == [
        f"shard-00000.mcap: manifest.json says {n0 + 5} samples, the shard holds {n0}; {fix}",
        f"shard-00001.mcap: manifest.json lists label sets [0123abcd], the shard holds []; {fix}",
        f"2 problem(s) found in {synthetic_dataset}",
    ]
    # Labelled for real, the rebuilt manifest agrees again: valid.
    assert run_cli(capsys, "label", str(synthetic_dataset), "--directions", "8", "--quiet")[0] == 0
    rc, out, _ = run_cli(capsys, "validate", str(synthetic_dataset))
    assert rc == 0, out
    # A shard labelled behind the manifest's back: its label set is named.
    man = json.loads(man_path.read_text())
    held = man["shards"][0]["label_sets"]
    assert len(held) == 1
    man["shards"][0]["label_sets"] = []
    sha = man["shards"][0]["sha256"]
    man_path.write_text(json.dumps(man))
    rc, out, _ = run_cli(capsys, "validate", str(synthetic_dataset))
    assert rc == 1 and man["shards"][0]["sha256"] == sha
    assert out.strip().splitlines()[0] == (
        f"shard-00000.mcap: manifest.json lists label sets [], the shard holds [{held[0]}]; {fix}"
    )
