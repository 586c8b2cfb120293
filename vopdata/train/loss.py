"""The VOP-Net training loss: ``L = alpha * L_IoU + (1 - alpha) * L_MSE`` (paper, alpha = 0.2).

``L_IoU = 1 - mean interval IoU`` over every direction of every sample and ``L_MSE`` is the mean
squared error over both endpoints, both from :mod:`vopdata.labels.metrics` so training and
evaluation measure the same thing.
"""

from __future__ import annotations

import torch

from vopdata.errors import ConfigError
from vopdata.labels.metrics import interval_iou_torch, mse_torch

__all__ = ["vop_loss", "vop_loss_terms"]


def vop_loss_terms(
    pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """The two loss terms, before weighting.

    Args:
        pred: (B, d, 2) predicted (v_lo, v_hi).
        target: (B, d, 2) label intervals, same shape.
        weight: (B,) sample weights > 0, or None: every sample alike (the paper's loss).
            Each term is then the weighted mean of the samples' own terms.

    Returns:
        ``(l_iou, l_mse)``: 0-d tensors, ``1 - mean IoU`` and the MSE.
    """
    if weight is None:
        l_iou = 1.0 - interval_iou_torch(pred, target).mean()
        return l_iou, mse_torch(pred, target)
    w = weight.to(pred.dtype) / weight.sum()  # (B,) summing to 1
    iou = interval_iou_torch(pred, target).mean(dim=-1)  # (B,) per sample
    se = ((pred - target) ** 2).mean(dim=(-2, -1))  # (B,) per sample, (m/s)^2
    return 1.0 - (w * iou).sum(), (w * se).sum()


def vop_loss(pred: torch.Tensor, target: torch.Tensor, alpha: float = 0.2) -> torch.Tensor:
    """``alpha * (1 - mean IoU) + (1 - alpha) * MSE``, a differentiable 0-d tensor.

    Args:
        pred: (B, d, 2) predicted (v_lo, v_hi).
        target: (B, d, 2) label intervals, same shape (no NaN rows: filter unlabelled samples).
        alpha: weight of the IoU term, in [0, 1].

    Raises:
        ConfigError: ``alpha`` is outside [0, 1].
        ValueError: the shapes differ or are not (..., d, 2).
    """
    if not 0.0 <= float(alpha) <= 1.0:
        raise ConfigError(f"alpha: must be in [0, 1], got {alpha}")
    l_iou, l_mse = vop_loss_terms(pred, target)
    return alpha * l_iou + (1.0 - alpha) * l_mse
