"""Exporting a trained VOP-Net for deployment (TorchScript by default, ``torch.export`` too).

The exported file needs only PyTorch to run, never vopdata::

    import json, torch
    extra = {"vopdata.json": ""}
    net = torch.jit.load("vopnet.ts", map_location="cpu", _extra_files=extra)
    meta = json.loads(extra["vopdata.json"])   # T, beams, range normalisation, d, v_max, ...
    v = net(scans)                             # (B, T, N) metres -> (B, d, 2) float32

The preprocessing (no-return handling, range clipping and normalisation, tangential and
temporal differences, the ego-motion warp) is part of the module, so ``scans`` are raw ranges.

What the export does to the model: BatchNorm layers are folded into the preceding conv in fp32
(so ``--half`` does not round BatchNorm statistics separately), the weights are cast to fp16
with ``half=True`` (inputs and outputs stay float32; preprocessing runs in fp32), the module
is scripted and frozen (``torch.jit.freeze``: attributes become constants). The result is
device-neutral: ``map_location="cuda"`` works on a Jetson. ``torch.jit.optimize_for_inference``
is not applied because it bakes in CPU-only (oneDNN) ops.

Deprecation warnings: PyTorch 2.13 marks ``torch.jit.*`` as deprecated in favour of
``torch.export``. The exporter silences those warnings while it runs; TorchScript still works
and is what libtorch on a Jetson loads. ``torch.jit.load`` itself warns in user code; wrap it in
``warnings.catch_warnings()`` with ``warnings.simplefilter("ignore", DeprecationWarning)``, or
use :func:`vopdata.models.runtime.load_exported` (this stage only writes). ``format="export"``
additionally writes a ``torch.export`` program (``.pt2``, load with
``torch.export.load(path).module()``), the format PyTorch recommends.
"""

from __future__ import annotations

import copy
import io
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import torch
from torch import nn

from vopdata import __version__
from vopdata.errors import ConfigError
from vopdata.io.outputs import check_output, write_bytes_atomic
from vopdata.models.runtime import METADATA_FILE, quiet_torchscript

if TYPE_CHECKING:
    from vopdata.models.vopnet import VOPNetConfig

__all__ = [
    "EXPORT_FORMATS",
    "METADATA_FILE",
    "EXPORT_SCHEMA",
    "build_metadata",
    "export_checkpoint",
    "export_model",
    "fold_batchnorm",
]

EXPORT_FORMATS = ("torchscript", "export")
EXPORT_SCHEMA = "vopdata-vopnet-export/1"  # bumped when the metadata or I/O contract changes


def fold_batchnorm(model: nn.Module) -> nn.Module:
    """Returns an eval-mode copy with each BatchNorm folded into the conv before it.

    Folding is done in the model's current dtype (fp32 for a trained model); outputs change by
    float rounding only (~1e-7 relative).
    """
    model = copy.deepcopy(model).eval()
    for module in model.modules():
        if not isinstance(module, nn.Sequential):
            continue
        children = list(module._modules.items())
        for (_, first), (bn_name, second) in zip(children, children[1:], strict=False):
            if isinstance(first, (nn.Conv1d, nn.Conv2d)) and isinstance(
                second, (nn.BatchNorm1d, nn.BatchNorm2d)
            ):
                fused = torch.nn.utils.fusion.fuse_conv_bn_eval(first, second)
                first.weight = fused.weight
                first.bias = fused.bias
                module._modules[bn_name] = nn.Identity()
    return model


def build_metadata(model: nn.Module, checkpoint: dict[str, Any] | None = None) -> dict[str, Any]:
    """The JSON stored next to the exported program.

    Args:
        model: a :class:`vopdata.models.VOPNet`.
        checkpoint: the checkpoint dict the model came from (label config, schema version,
            metrics, step), or None for a model that never was a checkpoint.

    Returns:
        A JSON-ready dict: ``T``, ``beams``, ``directions`` (d), ``v_max``, ``range_max``,
        ``range_normalisation``, ``ego_motion``, the I/O contract, ``model_config``,
        ``label_config``, ``schema_version`` and provenance.
    """
    from vopdata.models import model_name_of

    cfg = cast("VOPNetConfig", model.config)
    ckpt = checkpoint or {}
    inputs: dict[str, Any] = {
        "scans": {
            "shape": ["B", cfg.span, cfg.beams],
            "dtype": "float32",
            "unit": "m",
            "order": "oldest frame first, current frame last",
            "beam_angle": "-pi + j * 2*pi / beams (robot frame, counter-clockwise)",
            "no_return": "+inf, NaN or any value >= range_max",
        }
    }
    if cfg.ego_motion:
        inputs["odom"] = {
            "shape": ["B", cfg.span, 3],
            "dtype": "float32",
            "meaning": "world-frame robot pose (x m, y m, yaw rad) at each frame",
        }
    return {
        "export_schema": EXPORT_SCHEMA,
        # T: samples per input, consecutive; the network looks at every history_stride-th.
        "T": cfg.span,
        "history_stride": cfg.history_stride,
        "beams": cfg.beams,
        "directions": cfg.directions,
        "v_max": cfg.v_max,
        "range_max": cfg.range_max,
        "range_normalisation": {
            "no_return_value": cfg.range_max,
            "clip": [0.0, cfg.range_max],
            "scale": 1.0 / cfg.range_max,
            "formula": "x = clip(where(isfinite(r), r, range_max), 0, range_max) / range_max",
        },
        "ego_motion": cfg.ego_motion,
        "inputs": inputs,
        "output": {
            "shape": ["B", cfg.directions, 2],
            "dtype": "float32",
            "meaning": "(v_lo, v_hi) safe speed interval in m/s per direction, "
            "0 <= v_lo <= v_hi <= v_max",
            "direction_angle": "-pi + k * 2*pi / directions (robot frame, counter-clockwise)",
        },
        "model_config": cfg.to_dict(),
        "model_name": model_name_of(model),
        "label_config": ckpt.get("label_config"),
        "schema_version": ckpt.get("schema_version"),
        "metrics": ckpt.get("metrics"),
        "step": ckpt.get("step"),
        "sample_period_ns": ckpt.get("sample_period_ns"),  # eval/viz warn on other periods
        "git_commit": ckpt.get("git_commit"),
        "vopdata_version": __version__,
        "torch_version": torch.__version__,
    }


def _example_inputs(model: nn.Module, batch: int = 2) -> tuple[torch.Tensor, ...]:
    cfg = cast("VOPNetConfig", model.config)
    gen = torch.Generator().manual_seed(0)
    scans = torch.rand(batch, cfg.span, cfg.beams, generator=gen) * cfg.range_max
    if cfg.ego_motion:
        return scans, torch.zeros(batch, cfg.span, 3)
    return (scans,)


def _atomic_write(path: Path, write) -> None:
    """Calls ``write(buffer)``, then writes the bytes atomically (temp file, fsync, rename).

    Serialising to memory first matters: torch's own file writer aborts the whole process on a
    failed write (a full disk), where a Python write raises an error that can be reported.
    """
    buf = io.BytesIO()
    write(buf)
    write_bytes_atomic(path, buf.getvalue())


def export_model(
    model: nn.Module,
    out_path: str | Path,
    *,
    format: str = "torchscript",
    half: bool = False,
    checkpoint: dict[str, Any] | None = None,
) -> list[Path]:
    """Exports a VOP-Net.

    Args:
        model: a :class:`vopdata.models.VOPNet` (any mode; a copy is exported in eval mode).
        out_path: the TorchScript file to write (any suffix; ``.ts`` or ``.pt`` are usual).
        format: ``"torchscript"`` writes ``out_path``; ``"export"`` writes ``out_path`` and a
            ``torch.export`` program next to it with the suffix ``.pt2``.
        half: store fp16 weights (inputs and outputs stay float32).
        checkpoint: checkpoint dict for the metadata (label config, schema version, ...).

    Returns:
        The paths written, TorchScript first.

    Raises:
        ConfigError: ``format`` is unknown.
    """
    if format not in EXPORT_FORMATS:
        raise ConfigError(f"format: must be one of {', '.join(EXPORT_FORMATS)}, got {format!r}")
    out_path = Path(out_path)
    if out_path.is_dir() or not out_path.name or out_path.name in {".", ".."}:
        raise ConfigError(f"--out {out_path}: is a folder; name the file to write, e.g. vopnet.ts")
    check_output(out_path, flag="--out")
    if format == "export" and out_path.suffix == ".pt2":
        raise ConfigError(
            f"--out {out_path}: with --format export the .pt2 program goes next to the "
            "TorchScript file; name that one .ts (e.g. vopnet.ts gives vopnet.ts and vopnet.pt2)"
        )
    meta = build_metadata(model, checkpoint)
    meta["dtype"] = "float16" if half else "float32"
    meta_json = json.dumps(meta, indent=2, sort_keys=True)
    net = fold_batchnorm(model).cpu()
    if half:
        net = net.half()
    examples = _example_inputs(model)

    with quiet_torchscript():
        scripted = torch.jit.freeze(torch.jit.script(net))
        _atomic_write(
            out_path,
            lambda buf: torch.jit.save(scripted, buf, _extra_files={METADATA_FILE: meta_json}),
        )
    written = [out_path]

    if format == "export":
        batch = torch.export.Dim("batch", min=1, max=65536)
        dynamic: tuple[dict[int, Any], ...] = tuple({0: batch} for _ in examples)
        program = torch.export.export(net, examples, dynamic_shapes=dynamic)
        pt2 = out_path.with_suffix(".pt2")
        _atomic_write(
            pt2, lambda buf: torch.export.save(program, buf, extra_files={METADATA_FILE: meta_json})
        )
        written.append(pt2)
    return written


def export_checkpoint(
    ckpt_path: str | Path,
    out_path: str | Path,
    *,
    format: str = "torchscript",
    half: bool = False,
) -> list[Path]:
    """Loads a training checkpoint and exports its model (see :func:`export_model`).

    Raises:
        CheckpointError: the checkpoint cannot be read or does not rebuild a model.
        ConfigError: ``format`` is unknown.
    """
    from vopdata.models import load_model_from_checkpoint

    if format not in EXPORT_FORMATS:
        raise ConfigError(f"format: must be one of {', '.join(EXPORT_FORMATS)}, got {format!r}")
    model, ckpt = load_model_from_checkpoint(ckpt_path)
    return export_model(model, out_path, format=format, half=half, checkpoint=ckpt)
