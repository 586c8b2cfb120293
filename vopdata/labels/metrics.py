"""Metrics that compare safe-velocity labels: interval IoU, MSE, false-safe and false-unsafe.

A label is an array of shape ``(..., d, 2)`` holding one speed interval ``(v_lo, v_hi)`` per
direction. An empty interval is written ``(0, 0)``; any interval with ``v_hi <= v_lo`` has
length 0 and counts as empty. With ``l(I) = max(v_hi - v_lo, 0)`` and ``I_cap = pred ∩ gt``:

* interval IoU per direction: ``l(I_cap) / (l(pred) + l(gt) - l(I_cap))``, and 1 where both
  intervals are empty (they agree exactly);
* MSE: mean of ``(pred - gt)**2`` over every element (both endpoints of every direction);
* false-safe ``FS = sum(l(pred) - l(I_cap)) / sum(l(pred))``: the share of the speeds the
  prediction calls safe that the ground truth calls unsafe (0 when nothing is predicted safe);
* false-unsafe ``FU = sum(l(gt) - l(I_cap)) / sum(l(gt))``: the share of truly safe speeds the
  prediction forbids (0 when nothing is truly safe).

The numpy functions are for evaluation; the ``*_torch`` versions are batched and
differentiable for the training loss ``L = 0.2 * (1 - mean IoU) + 0.8 * MSE``. torch is
imported only inside the torch functions, so numpy-only users never need it.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover - typing only
    import torch

__all__ = [
    "interval_iou",
    "mse",
    "false_safe",
    "false_unsafe",
    "region_metrics",
    "per_sample_metrics",
    "interval_iou_torch",
    "mse_torch",
    "false_safe_torch",
    "false_unsafe_torch",
]


def _check_pair(pred: np.ndarray | torch.Tensor, gt: np.ndarray | torch.Tensor) -> None:
    if pred.shape != gt.shape:
        raise ValueError(f"pred and gt must have the same shape, got {pred.shape} and {gt.shape}")
    if pred.ndim < 1 or pred.shape[-1] != 2:
        raise ValueError(f"labels must have shape (..., d, 2), got {tuple(pred.shape)}")


def _lengths_np(pred: np.ndarray, gt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Returns l(pred), l(gt), l(pred ∩ gt), each of shape (..., d), float64."""
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    _check_pair(pred, gt)
    lp = np.maximum(pred[..., 1] - pred[..., 0], 0.0)  # (..., d)
    lg = np.maximum(gt[..., 1] - gt[..., 0], 0.0)  # (..., d)
    li = np.maximum(
        np.minimum(pred[..., 1], gt[..., 1]) - np.maximum(pred[..., 0], gt[..., 0]), 0.0
    )
    # An empty interval intersects nothing, wherever its endpoints sit.
    li = np.where((lp > 0.0) & (lg > 0.0), li, 0.0)
    return lp, lg, li


def interval_iou(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """Per-direction interval IoU.

    Args:
        pred: (..., d, 2) predicted intervals (v_lo, v_hi).
        gt: (..., d, 2) ground-truth intervals, same shape.

    Returns:
        (..., d) float64 IoU in [0, 1]; 1 where both intervals are empty.
    """
    lp, lg, li = _lengths_np(pred, gt)
    union = lp + lg - li  # (..., d)
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0.0, li / np.where(union > 0.0, union, 1.0), 1.0)
    return iou


def mse(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean squared error over every endpoint of every direction, in (m/s)^2."""
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    _check_pair(pred, gt)
    return float(np.mean((pred - gt) ** 2))


def false_safe(pred: np.ndarray, gt: np.ndarray) -> float:
    """FS = sum(l_pred - l_cap) / sum(l_pred); 0 when no speed is predicted safe."""
    lp, _, li = _lengths_np(pred, gt)
    total = float(lp.sum())
    return float((lp - li).sum() / total) if total > 0.0 else 0.0


def false_unsafe(pred: np.ndarray, gt: np.ndarray) -> float:
    """FU = sum(l_gt - l_cap) / sum(l_gt); 0 when no speed is truly safe."""
    _, lg, li = _lengths_np(pred, gt)
    total = float(lg.sum())
    return float((lg - li).sum() / total) if total > 0.0 else 0.0


def region_metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, float]:
    """Summary for evaluation.

    Returns:
        ``{"iou": mean per-direction IoU, "mse": ..., "fs": ..., "fu": ...}`` as floats.
    """
    return {
        "iou": float(np.mean(interval_iou(pred, gt))),
        "mse": mse(pred, gt),
        "fs": false_safe(pred, gt),
        "fu": false_unsafe(pred, gt),
    }


def per_sample_metrics(pred: np.ndarray, gt: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`region_metrics` of every sample at once.

    Args:
        pred: (n, d, 2) predicted intervals. gt: (n, d, 2) ground truth, same shape.

    Returns:
        ``{"iou", "mse", "fs", "fu"}`` -> (n,) float64, row i equal to
        ``region_metrics(pred[i], gt[i])``.
    """
    lp, lg, li = _lengths_np(pred, gt)  # (n, d) each
    union = lp + lg - li
    with np.errstate(divide="ignore", invalid="ignore"):
        iou = np.where(union > 0.0, li / np.where(union > 0.0, union, 1.0), 1.0)
    diff = np.asarray(pred, np.float64) - np.asarray(gt, np.float64)  # (n, d, 2)
    tp, tg = lp.sum(axis=1), lg.sum(axis=1)  # (n,)
    with np.errstate(divide="ignore", invalid="ignore"):
        fs = np.where(tp > 0.0, (lp - li).sum(axis=1) / np.where(tp > 0.0, tp, 1.0), 0.0)
        fu = np.where(tg > 0.0, (lg - li).sum(axis=1) / np.where(tg > 0.0, tg, 1.0), 0.0)
    return {"iou": iou.mean(axis=1), "mse": (diff**2).mean(axis=(1, 2)), "fs": fs, "fu": fu}


# --------------------------------------------------------------------------- torch versions


def _lengths_torch(
    pred: torch.Tensor, gt: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    import torch

    _check_pair(pred, gt)
    lp = torch.clamp(pred[..., 1] - pred[..., 0], min=0.0)  # (..., d)
    lg = torch.clamp(gt[..., 1] - gt[..., 0], min=0.0)  # (..., d)
    li = torch.clamp(
        torch.minimum(pred[..., 1], gt[..., 1]) - torch.maximum(pred[..., 0], gt[..., 0]),
        min=0.0,
    )
    li = torch.where((lp > 0.0) & (lg > 0.0), li, torch.zeros_like(li))
    return lp, lg, li


def interval_iou_torch(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Differentiable per-direction interval IoU, same rules as :func:`interval_iou`.

    Args:
        pred: (..., d, 2) predicted intervals; gradients flow into it.
        gt: (..., d, 2) ground truth, same shape.

    Returns:
        (..., d) IoU in [0, 1], in pred's dtype; 1 where both intervals are empty.
    """
    import torch

    lp, lg, li = _lengths_torch(pred, gt)
    union = lp + lg - li  # (..., d)
    nonempty = union > 0.0
    # Divide by a safe denominator so the masked branch carries no NaN gradient.
    safe = torch.where(nonempty, union, torch.ones_like(union))
    return torch.where(nonempty, li / safe, torch.ones_like(union))


def mse_torch(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """Mean squared error over every endpoint, a 0-d tensor."""
    _check_pair(pred, gt)
    return ((pred - gt) ** 2).mean()


def false_safe_torch(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """FS over the whole batch as a 0-d tensor; 0 when no speed is predicted safe."""
    import torch

    lp, _, li = _lengths_torch(pred, gt)
    total = lp.sum()
    return torch.where(total > 0, (lp - li).sum() / torch.clamp(total, min=1e-12), total * 0)


def false_unsafe_torch(pred: torch.Tensor, gt: torch.Tensor) -> torch.Tensor:
    """FU over the whole batch as a 0-d tensor; 0 when no speed is truly safe."""
    import torch

    _, lg, li = _lengths_torch(pred, gt)
    total = lg.sum()
    return torch.where(total > 0, (lg - li).sum() / torch.clamp(total, min=1e-12), total * 0)
