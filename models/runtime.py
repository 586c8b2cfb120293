"""Running a VOP-Net: the device, AMP and batched-prediction helpers that training and
evaluation share, and one loader for every file a model comes in.

:func:`load_predictor` takes a training checkpoint (``.pt``), a TorchScript export or a
``torch.export`` program (``.pt2``); all three carry the label config they were trained on, so
``vopdata eval`` and ``vopdata viz`` accept any of them.
"""

from __future__ import annotations

import contextlib
import json
import os
import warnings
import zipfile
from collections.abc import Iterator
from contextlib import nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vopdata.errors import CheckpointError, ConfigError

__all__ = [
    "METADATA_FILE",
    "PREDICT_BATCH",
    "Predictor",
    "amp_context",
    "load_exported",
    "load_predictor",
    "predict",
    "quiet_torchscript",
    "resolve_device",
]

METADATA_FILE = "vopdata.json"  # an export's JSON in ``_extra_files`` / ``extra_files``
# Matches PyTorch's "`torch.jit.script` is deprecated ..." family of warnings.
_JIT_DEPRECATION = r"`torch\.jit\.[A-Za-z_]+` is deprecated"


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto``, ``cpu`` or ``cuda[:k]`` as a device; ``cuda`` means this rank's local GPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise ConfigError(f"device={name!r}: CUDA is not available on this machine")
        if name == "cuda":
            name = f"cuda:{local_rank}"
        torch.cuda.set_device(torch.device(name))
    return torch.device(name)


def amp_context(amp: str, device: torch.device):
    """bf16 autocast on CUDA devices that support it (``amp`` auto/bf16), fp32 otherwise."""
    if amp == "off" or device.type != "cuda":
        if amp == "bf16" and device.type != "cuda":
            raise ConfigError("amp='bf16': needs a CUDA device; use amp='auto' or 'off' on CPU")
        return nullcontext
    if not torch.cuda.is_bf16_supported():
        if amp == "bf16":
            raise ConfigError("amp='bf16': this CUDA device does not support bfloat16")
        return nullcontext
    return lambda: torch.autocast(device_type="cuda", dtype=torch.bfloat16)


def predict(model, data, idx=None, *, batch_size: int = 1024, device=None, autocast=nullcontext):
    """Run ``model`` on samples of ``data`` (a :class:`vopdata.models.inputs.TrainArrays`).

    Args:
        model: a VOP-Net (its ``training`` flag is left as it is; call ``.eval()`` first).
        data: the samples' tensors.
        idx: (n,) int64 indices into ``data`` (default: all).
        batch_size: samples per forward pass.
        device: where to run (default: the model's device).
        autocast: a context-manager factory (bf16 autocast on CUDA, nullcontext on CPU).

    Returns:
        (n, d, 2) float32 CPU tensor of predictions.
    """
    if device is None:
        device = next(model.parameters()).device
    if idx is None:
        idx = torch.arange(len(data))
    idx = idx.to(data.history.device)
    outs = []
    with torch.no_grad():
        for s in range(0, int(idx.numel()), batch_size):
            scans, _, odom = data.gather(idx[s : s + batch_size])
            scans = scans.to(device, non_blocking=True)  # (b, T, N)
            with autocast():
                if odom is not None:
                    pred = model(scans, odom.to(device, non_blocking=True))
                else:
                    pred = model(scans)
            outs.append(pred.float().cpu())  # (b, d, 2)
    if not outs:
        return torch.zeros((0, data.meta.directions, 2), dtype=torch.float32)
    return torch.cat(outs, 0)


PREDICT_BATCH = 256  # samples per forward pass of Predictor.predict
DESIGN_PERIOD_NS = 20_000_000  # VOP-Net's training recipes step at 50 Hz


@dataclass(frozen=True)
class Predictor:
    """A loaded model (training checkpoint or export) and the facts its users need.

    Attributes:
        module: the torch module; ``module(scans)`` or ``module(scans, odom)``.
        source: ``"checkpoint"`` or ``"export"``.
        path: the file it came from.
        history: T, frames per sample.
        beams: N, beams the model expects.
        directions: d of its output.
        v_max: its output bound, m/s.
        ego_motion: whether it takes odometry as a second input.
        label_set: the label-set id it was trained on, when the file says.
        label_config: the trained-on label config (a :class:`~vopdata.records.LabelMeta` as a
            dict), when the file says.
        step: the training step the weights come from, when the file says.
        device: where ``module`` runs.
    """

    module: Any
    source: str
    path: str
    history: int
    beams: int
    directions: int
    v_max: float
    ego_motion: bool
    label_set: str | None = None
    label_config: dict | None = None
    step: int | None = None
    device: torch.device = torch.device("cpu")
    sample_period_ns: int | None = None  # of its training data, when the file says

    def period_warning(self, data_period_ns: int | None, what: str) -> str | None:
        """One line when ``what``'s sample period differs from the training data's by > 10 %.

        A model's T-frame history means T sample periods: at another period the same frames
        span another stretch of time. Files that record no period are taken as the 20 ms
        (50 Hz) of VOP-Net's training recipes.
        """
        if not data_period_ns:
            return None
        trained = self.sample_period_ns or DESIGN_PERIOD_NS
        if abs(data_period_ns / trained - 1.0) <= 0.1:
            return None
        note = "" if self.sample_period_ns else " (assumed: the file records no period)"
        return (
            f"{self.path}: trained on samples every {trained / 1e6:.1f} ms{note}, {what} has "
            f"{data_period_ns / 1e6:.1f} ms: its {self.history}-frame history spans "
            f"{self.history * data_period_ns / 1e6:.0f} ms instead of "
            f"{self.history * trained / 1e6:.0f} ms; convert bags with `vopdata collect bag "
            f"--rate {1e9 / trained:g}`, or train on data of this period"
        )

    def require_beams(self, beams: int, what: str) -> None:
        """Refuse scans of another LiDAR layout: ``what`` names them (``DATA``, ``the scenario``).

        Raises:
            CheckpointError: one line naming the model file and both beam counts.
        """
        if int(beams) != self.beams:
            raise CheckpointError(
                f"{self.path}: the model takes {self.beams}-beam scans, {what} has {int(beams)} "
                "beams; use data from the same LiDAR layout"
            )

    def __call__(self, scans, odom=None) -> np.ndarray:
        """:meth:`predict`; arrays or torch tensors (any device, with grad or not) in."""
        arrays = [x.detach().cpu().numpy() if torch.is_tensor(x) else x for x in (scans, odom)]
        return self.predict(*arrays)

    def predict(self, scans: np.ndarray, odom: np.ndarray | None = None) -> np.ndarray:
        """(n, T, N) ranges [+ (n, T, 3) poses] -> (n, d, 2) float32 (v_lo, v_hi)."""
        outs = []
        with torch.no_grad():
            for s in range(0, len(scans), PREDICT_BATCH):
                batch = np.ascontiguousarray(scans[s : s + PREDICT_BATCH], np.float32)
                x = torch.from_numpy(batch).to(self.device)  # (b, T, N)
                if self.ego_motion:
                    assert odom is not None  # indexed below: an ego-motion model needs poses
                    o = np.ascontiguousarray(odom[s : s + PREDICT_BATCH], np.float32)
                    y = self.module(x, torch.from_numpy(o).to(self.device))  # (b, T, 3) poses
                else:
                    y = self.module(x)
                outs.append(y.float().cpu().numpy())  # (b, d, 2)
        if not outs:
            return np.zeros((0, self.directions, 2), np.float32)
        return np.concatenate(outs)


@contextlib.contextmanager
def quiet_torchscript() -> Iterator[None]:
    """Silences TorchScript's deprecation warnings (and only those): exporting and loading."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=_JIT_DEPRECATION, category=DeprecationWarning)
        yield


def load_exported(
    path: str | Path, *, map_location: str | torch.device = "cpu"
) -> tuple[torch.nn.Module, dict[str, Any]]:
    """Loads an export written by :func:`vopdata.export.export_model`: ``(module, metadata)``.

    A ``.pt2`` path is read with ``torch.export.load`` (the returned module is
    ``program.module()``); anything else with ``torch.jit.load`` (its deprecation warning is
    silenced).

    Raises:
        CheckpointError: the file is missing, unreadable, or carries no vopdata metadata.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such exported model")
    extra = {METADATA_FILE: ""}
    try:
        if path.suffix == ".pt2":
            program = torch.export.load(path, extra_files=extra)
            module = program.module()
        else:
            with quiet_torchscript():
                module = torch.jit.load(str(path), map_location=map_location, _extra_files=extra)
    except (RuntimeError, ValueError, OSError) as exc:
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise CheckpointError(f"{path}: not a loadable exported model ({first[:200]})") from exc
    raw = extra[METADATA_FILE]
    if not raw:
        raise CheckpointError(f"{path}: no {METADATA_FILE} metadata; not a vopdata export")
    meta = json.loads(raw.decode() if isinstance(raw, bytes) else raw)
    return module, meta


def _is_torchscript(path: Path) -> bool:
    """TorchScript archives hold ``code/``; ``torch.save`` checkpoints hold only ``data.pkl``."""
    try:
        with zipfile.ZipFile(path) as z:
            names = z.namelist()
    except (zipfile.BadZipFile, OSError):
        return False
    return any("/code/" in n or n.endswith("/constants.pkl") for n in names)


def load_predictor(path: str | os.PathLike, *, map_location: Any = "cpu") -> Predictor:
    """Load a training checkpoint (``.pt``) or an export (TorchScript, or ``.pt2``).

    Args:
        path: the file.
        map_location: the device to run on. A ``.pt2`` program always runs on the CPU: a
            ``torch.export`` module cannot be moved after loading.

    Raises:
        CheckpointError: missing or unusable file (one line naming it).
    """
    from vopdata.models.checkpoint import load_model_from_checkpoint

    path = Path(path)
    device = torch.device(map_location)
    if not path.is_file():
        raise CheckpointError(
            f"{path}: no such checkpoint or exported model; pass RUN/best.pt or an export "
            "written by `vopdata export`"
        )
    if path.suffix == ".pt2" or _is_torchscript(path):
        if path.suffix == ".pt2":
            device = torch.device("cpu")
        module, meta = load_exported(path, map_location=device)
        try:
            label = meta.get("label_config")
            label = label if isinstance(label, dict) else None
            step = meta.get("step")
            return Predictor(
                module=module,
                source="export",
                path=str(path),
                history=int(meta["T"]),
                beams=int(meta["beams"]),
                directions=int(meta["directions"]),
                v_max=float(meta["v_max"]),
                ego_motion=bool(meta.get("ego_motion", False)),
                label_set=label.get("config_id") if label else None,
                label_config=label,
                step=int(step) if step is not None else None,
                device=device,
                sample_period_ns=meta.get("sample_period_ns"),
            )
        except (KeyError, TypeError, ValueError) as exc:
            raise CheckpointError(
                f"{path}: export metadata lacks {exc}; re-export it with `vopdata export`"
            ) from exc
    model, ckpt = load_model_from_checkpoint(path, map_location=device)
    cfg = model.config
    label = ckpt.get("label_config")
    label = label if isinstance(label, dict) else None
    return Predictor(
        module=model,
        source="checkpoint",
        path=str(path),
        history=cfg.span,  # samples per input (T when the stride is 1)
        beams=cfg.beams,
        directions=cfg.directions,
        v_max=float(cfg.v_max),
        ego_motion=cfg.ego_motion,
        label_set=label.get("config_id") if label else None,
        label_config=label,
        step=int(ckpt["step"]),
        device=device,
        sample_period_ns=ckpt.get("sample_period_ns"),
    )
