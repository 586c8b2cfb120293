"""vop_loss = alpha * (1 - mean IoU) + (1 - alpha) * MSE."""

from __future__ import annotations

import pytest
import torch

from vopdata.errors import ConfigError
from vopdata.train.loss import vop_loss, vop_loss_terms


def test_perfect_prediction_has_zero_loss() -> None:
    target = torch.tensor([[[0.0, 2.0], [0.0, 0.0], [1.0, 4.5]]])  # (1, d=3, 2), one empty
    assert float(vop_loss(target.clone(), target)) == 0.0


def test_hand_computed_value() -> None:
    pred = torch.tensor([[[0.0, 2.0], [1.0, 3.0]]])
    target = torch.tensor([[[1.0, 2.0], [0.0, 0.0]]])
    # IoU: [0,2] vs [1,2] -> 1/2; [1,3] vs empty -> 0. Mean IoU 0.25.
    # MSE: (1 + 0 + 1 + 9) / 4 = 2.75.
    l_iou, l_mse = vop_loss_terms(pred, target)
    assert float(l_iou) == pytest.approx(0.75)
    assert float(l_mse) == pytest.approx(2.75)
    assert float(vop_loss(pred, target)) == pytest.approx(0.2 * 0.75 + 0.8 * 2.75)
    assert float(vop_loss(pred, target, alpha=1.0)) == pytest.approx(0.75)


def test_gradient_is_finite_including_empty_intervals() -> None:
    pred = torch.tensor([[[0.5, 0.5], [1.0, 3.0], [0.0, 0.0]]], requires_grad=True)
    target = torch.tensor([[[0.0, 0.0], [0.5, 2.0], [0.0, 0.0]]])
    vop_loss(pred, target).backward()
    assert torch.isfinite(pred.grad).all()
    assert pred.grad.abs().sum() > 0


def test_alpha_out_of_range() -> None:
    x = torch.zeros(1, 2, 2)
    with pytest.raises(ConfigError, match="alpha"):
        vop_loss(x, x, alpha=1.5)


def test_sample_weights_count_a_sample_as_often_as_its_weight() -> None:
    """Weight 2 on a sample gives the unweighted terms of a batch holding it twice."""
    gen = torch.Generator().manual_seed(0)
    hi = torch.rand(3, 5, generator=gen) * 4.0
    pred = torch.stack([hi * torch.rand(3, 5, generator=gen), hi], dim=-1)  # (3, d=5, 2)
    hi = torch.rand(3, 5, generator=gen) * 4.0
    target = torch.stack([hi * torch.rand(3, 5, generator=gen), hi], dim=-1)
    got = vop_loss_terms(pred, target, torch.tensor([2.0, 1.0, 1.0]))
    twice = vop_loss_terms(pred[[0, 0, 1, 2]], target[[0, 0, 1, 2]])
    for a, b in zip(got, twice, strict=True):
        assert float(a) == pytest.approx(float(b), rel=1e-6)
    even = vop_loss_terms(pred, target, torch.full((3,), 0.5))
    for a, b in zip(even, vop_loss_terms(pred, target), strict=True):
        assert float(a) == pytest.approx(float(b), rel=1e-6)
