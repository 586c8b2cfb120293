"""Export: golden outputs, loading without vopdata, metadata, fp16, torch.export, the CLI."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import pytest
import torch
from warncapture import captured

from vopdata.cli import main as cli_main
from vopdata.errors import CheckpointError, ConfigError
from vopdata.export import METADATA_FILE, export_checkpoint, export_model
from vopdata.models import VOPNetConfig, vopnet
from vopdata.models.checkpoint import CHECKPOINT_FORMAT, CHECKPOINT_VERSION
from vopdata.models.runtime import load_exported

BEAMS, HISTORY, DIRECTIONS = 64, 3, 16


def _deterministic(model: torch.nn.Module) -> torch.nn.Module:
    """Sets every weight and BatchNorm statistic from a formula (no RNG), in eval mode."""
    with torch.no_grad():
        for i, (name, t) in enumerate(model.state_dict().items()):
            if not t.is_floating_point():
                continue
            v = torch.sin(0.37 * torch.arange(t.numel(), dtype=torch.float64) + i)  # [-1, 1]
            if name.endswith("running_var"):
                v = 1.0 + 0.5 * v
            elif t.dim() == 1 and name.endswith("weight"):  # BatchNorm gamma
                v = 1.0 + 0.2 * v
            elif t.dim() > 1:
                v = v * (2.0 / (t.numel() / t.shape[0])) ** 0.5
            else:
                v = 0.1 * v
            t.copy_(v.reshape(t.shape))
    return model.eval()


def _inputs(batch: int = 2) -> torch.Tensor:
    """(B, T, N) fixed ranges from a formula, with a no-return and a NaN beam."""
    j = torch.arange(BEAMS, dtype=torch.float32)
    scans = torch.stack(
        [
            torch.stack([5.0 + 4.0 * torch.sin(0.1 * j * (t + 1) + b) for t in range(HISTORY)])
            for b in range(batch)
        ]
    )
    scans[0, -1, 3] = float("inf")
    scans[-1, 0, 7] = float("nan")
    return scans


# Eager outputs of the deterministic model on _inputs(); they change only if the architecture or
# preprocessing changes (then re-derive them on purpose).
GOLDEN = {
    (0, 0): (1.200365, 2.121572),
    (0, 5): (0.99209, 2.564083),
    (1, 3): (1.19484, 2.655166),
    (1, 15): (1.075085, 2.319347),
}


def _golden_model() -> torch.nn.Module:
    return _deterministic(vopnet(beams=BEAMS, history=HISTORY, directions=DIRECTIONS))


def _checkpoint(model, path: Path) -> Path:
    torch.save(
        {
            "format": CHECKPOINT_FORMAT,
            "format_version": CHECKPOINT_VERSION,
            "model_config": model.config.to_dict(),
            "model_state": model.state_dict(),
            "train_config": {"lr": 1e-3},
            "label_config": {"config_id": "test-d16", "directions": DIRECTIONS, "v_max": 4.5},
            "schema_version": "1.0.0",
            "metrics": {"val_iou": 0.42},
            "step": 123,
            "git_commit": "abc123",
        },
        path,
    )
    return path


@pytest.fixture(scope="module")
def golden_export(tmp_path_factory) -> tuple[torch.nn.Module, list[Path]]:
    """The golden model exported once in both formats (exporting costs ~1-2 s).

    Exporting must be quiet: no DeprecationWarning and no logged warning reaches the user.
    """
    tmp = tmp_path_factory.mktemp("export")
    model = _golden_model()
    ckpt = _checkpoint(model, tmp / "best.pt")
    with captured() as (caught, records):
        paths = export_checkpoint(ckpt, tmp / "vopnet.ts", format="export")
    noisy = [str(w.message) for w in caught if issubclass(w.category, DeprecationWarning)]
    assert not noisy, f"export is not warning-clean: {noisy}"
    assert not records, f"export logged warnings: {[r.getMessage() for r in records]}"
    return model, paths


def test_golden_outputs(golden_export) -> None:
    model, paths = golden_export
    x = _inputs()
    with torch.no_grad():
        eager = model(x)
    for (b, k), expected in GOLDEN.items():
        assert eager[b, k].tolist() == pytest.approx(expected, abs=1e-5)
    assert eager[..., 1].std() > 0.05  # the golden model is not a constant
    for path in paths:
        net, _ = load_exported(path)
        torch.testing.assert_close(net(x), eager, atol=1e-5, rtol=0)


def test_metadata(golden_export) -> None:
    model, paths = golden_export
    assert [p.suffix for p in paths] == [".ts", ".pt2"]
    for path in paths:
        _, meta = load_exported(path)
        assert meta["T"] == HISTORY and meta["beams"] == BEAMS and meta["directions"] == DIRECTIONS
        assert meta["v_max"] == 4.5 and meta["range_max"] == 10.0
        assert meta["range_normalisation"]["scale"] == pytest.approx(0.1)
        assert meta["label_config"]["config_id"] == "test-d16"
        assert meta["schema_version"] == "1.0.0"
        assert meta["step"] == 123 and meta["git_commit"] == "abc123"
        assert meta["dtype"] == "float32"
        assert VOPNetConfig.from_dict(meta["model_config"]) == model.config


# Runs with -I (no user site, no PYTHONPATH) and vopdata made unimportable.
_NO_VOPDATA = textwrap.dedent(
    """
    import json, sys, warnings
    sys.modules["vopdata"] = None  # any "import vopdata..." now raises ImportError
    import torch
    ts, pt2, inp, out = sys.argv[1:5]
    x = torch.load(inp, weights_only=True)
    extra = {"vopdata.json": ""}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit.load is "deprecated"
        net = torch.jit.load(ts, map_location="cpu", _extra_files=extra)
    meta = json.loads(extra["vopdata.json"])
    program = torch.export.load(pt2).module()
    try:
        import vopdata  # noqa: F401
        loaded = True
    except ImportError:
        loaded = False
    torch.save({"ts": net(x), "pt2": program(x), "T": meta["T"], "vopdata": loaded}, out)
    """
)


def test_loads_with_torch_alone_in_a_subprocess(golden_export, tmp_path: Path) -> None:
    model, (ts, pt2) = golden_export
    x = _inputs(batch=3)  # another batch size than exported with: the batch dim is dynamic
    torch.save(x, tmp_path / "in.pt")
    (tmp_path / "run.py").write_text(_NO_VOPDATA)
    proc = subprocess.run(
        [sys.executable, "-I", "run.py", str(ts), str(pt2), "in.pt", "out.pt"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    got = torch.load(tmp_path / "out.pt", weights_only=True)
    assert got["vopdata"] is False and got["T"] == HISTORY
    with torch.no_grad():
        eager = model(x)
    torch.testing.assert_close(got["ts"], eager, atol=1e-5, rtol=0)
    torch.testing.assert_close(got["pt2"], eager, atol=1e-5, rtol=0)


def test_half_export_keeps_the_constraints(tmp_path: Path) -> None:
    model = _golden_model()
    (path,) = export_model(model, tmp_path / "half.ts", half=True)
    net, meta = load_exported(path)
    assert meta["dtype"] == "float16"
    x = _inputs()
    y = net(x)
    assert y.dtype == torch.float32
    assert ((y[..., 0] >= 0) & (y[..., 0] <= y[..., 1]) & (y[..., 1] <= 4.5)).all()
    with torch.no_grad():
        torch.testing.assert_close(y, model(x), atol=3e-2, rtol=0)


def test_ego_motion_export_matches_eager(tmp_path: Path) -> None:
    model = _deterministic(
        vopnet(beams=BEAMS, history=HISTORY, directions=DIRECTIONS, ego_motion=True)
    )
    x = _inputs()
    odom = torch.tensor([[0.0, 0.0, 0.0], [0.2, 0.05, 0.1], [0.4, 0.1, 0.2]]).expand(2, 3, 3)
    paths = export_model(model, tmp_path / "ego.ts", format="export")
    with torch.no_grad():
        eager = model(x, odom)
    for path in paths:
        net, meta = load_exported(path)
        assert meta["ego_motion"] is True and meta["inputs"]["odom"]["shape"] == ["B", HISTORY, 3]
        torch.testing.assert_close(net(x, odom), eager, atol=1e-5, rtol=0)


def test_cli_export(golden_export, tmp_path: Path, capsys) -> None:
    model, _ = golden_export
    ckpt = _checkpoint(model, tmp_path / "last.pt")
    out = tmp_path / "deploy" / "vopnet.ts"
    assert cli_main(["export", str(ckpt), "--out", str(out)]) == 0
    assert out.is_file() and not out.with_suffix(".pt2").exists()
    assert "wrote" in capsys.readouterr().out
    assert cli_main(["export", str(tmp_path / "missing.pt"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "no such checkpoint file" in err


def test_bad_format_and_bad_export_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="format: must be one of torchscript, export"):
        export_model(vopnet(beams=BEAMS, history=1, directions=8), tmp_path / "x.ts", format="onnx")
    junk = tmp_path / "junk.ts"
    junk.write_bytes(b"not a model")
    with pytest.raises(CheckpointError, match=r"junk\.ts: not a loadable exported model"):
        load_exported(junk)
    plain = tmp_path / "plain.ts"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        torch.jit.script(torch.nn.Identity()).save(str(plain))
    with pytest.raises(CheckpointError, match=f"no {METADATA_FILE} metadata"):
        load_exported(plain)


def test_out_path_that_would_clobber_or_is_a_folder(tmp_path: Path) -> None:
    net = vopnet(beams=BEAMS, history=1, directions=8)
    with pytest.raises(ConfigError, match="is a folder"):
        export_model(net, tmp_path)
    with pytest.raises(ConfigError, match=r"m\.pt2: with --format export"):
        export_model(net, tmp_path / "m.pt2", format="export")
    assert list(tmp_path.iterdir()) == []
