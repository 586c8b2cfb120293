"""The README's main job, end to end at a tiny size: every stage runs and its output exists."""

from __future__ import annotations

import json

import pytest

pytest.importorskip("mujoco")
pytest.importorskip("torch")
pytest.importorskip("rerun")


def test_demo_runs_every_stage(tmp_path, capsys):
    from vopdata.cli import main
    from vopdata.viz.rerun_adapter import read_recording

    out = tmp_path / "demo"
    rc = main(["demo", "--out", str(out), "--workers", "1", "--envs", "4", "--steps", "30",
               "--train-minutes", "0.05"])  # fmt: skip
    printed = capsys.readouterr().out
    assert rc == 0, printed
    for stage in ("collect", "collect held-out", "train", "eval", "export", "viz"):
        assert f"== {stage} done" in printed
    manifest = json.loads((out / "data" / "manifest.json").read_text())
    assert manifest["samples"] == 6 * 4 * 30 and manifest["label_sets"]
    assert (out / "run" / "best.pt").is_file() and (out / "vopnet.ts").is_file()
    # The demo trains the recommended model (vopdata train's default stays the paper's vopnet).
    from vopdata.models import read_checkpoint

    ckpt = read_checkpoint(out / "run" / "best.pt")
    assert ckpt["model_name"] == "vopnet-static" and ckpt["model_config"]["ego_motion"] is True
    recording = read_recording(out / "heldout.rrd")
    assert {"velocity/gt", "velocity/pred", "metrics/iou"} <= recording.entity_paths
    assert list((out / "stills").glob("*.png"))
    assert "rerun recording" in printed and str(out / "heldout.rrd") in printed
