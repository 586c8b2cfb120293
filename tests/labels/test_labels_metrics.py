"""Label metrics on hand-computed cases, and numpy == torch."""

from __future__ import annotations

import numpy as np
import pytest

from vopdata.labels.metrics import (
    false_safe,
    false_unsafe,
    interval_iou,
    mse,
    region_metrics,
)

# Four directions: partial overlap, both empty, pred safe where gt is empty, disjoint.
PRED = np.array([[0.0, 2.0], [0.0, 0.0], [1.0, 3.0], [0.0, 1.0]])
GT = np.array([[1.0, 3.0], [0.0, 0.0], [0.0, 0.0], [2.0, 3.0]])


def test_hand_computed_iou():
    # [0,2] vs [1,3]: inter 1, union 3; both empty -> 1; [1,3] vs empty -> 0; disjoint -> 0.
    np.testing.assert_allclose(interval_iou(PRED, GT), [1 / 3, 1.0, 0.0, 0.0])
    assert interval_iou(PRED[None, None], GT[None, None]).shape == (1, 1, 4)


def test_hand_computed_mse_fs_fu():
    # squared errors: 1+1, 0+0, 1+9, 4+4 = 20 over 8 endpoints
    assert mse(PRED, GT) == pytest.approx(20 / 8)
    # l_pred = 2, 0, 2, 1 (sum 5); l_gt = 2, 0, 0, 1 (sum 3); l_cap = 1, 0, 0, 0 (sum 1)
    assert false_safe(PRED, GT) == pytest.approx((5 - 1) / 5)
    assert false_unsafe(PRED, GT) == pytest.approx((3 - 1) / 3)
    assert region_metrics(PRED, GT) == pytest.approx(
        {"iou": (1 / 3 + 1) / 4, "mse": 2.5, "fs": 0.8, "fu": 2 / 3}
    )


def test_perfect_and_degenerate():
    assert region_metrics(GT, GT) == {"iou": 1.0, "mse": 0.0, "fs": 0.0, "fu": 0.0}
    empty = np.zeros((3, 2))
    full = np.tile([0.0, 4.5], (3, 1))
    assert false_safe(empty, full) == 0.0  # nothing predicted safe: no false-safe speed
    assert false_unsafe(empty, full) == 1.0
    assert false_safe(full, empty) == 1.0
    assert false_unsafe(full, empty) == 0.0
    # An inverted predicted interval counts as empty.
    np.testing.assert_allclose(interval_iou(np.array([[3.0, 1.0]]), np.array([[0.0, 0.0]])), [1.0])
    with pytest.raises(ValueError, match="same shape"):
        interval_iou(PRED, GT[:3])


def test_torch_matches_numpy_and_is_differentiable():
    torch = pytest.importorskip("torch")
    from vopdata.labels.metrics import (
        false_safe_torch,
        false_unsafe_torch,
        interval_iou_torch,
        mse_torch,
    )

    rng = np.random.default_rng(0)
    lo = rng.uniform(0, 3, (4, 8, 360))
    gt = np.stack([lo, lo + rng.uniform(-1, 2, lo.shape)], -1)
    gt[gt[..., 1] <= gt[..., 0]] = 0.0  # empty intervals as the labeller writes them
    pred = gt + rng.normal(0, 0.3, gt.shape)
    pred[:, 0, :10] = 0.0  # some empties in both
    gt[:, 0, :10] = 0.0
    p = torch.tensor(pred, requires_grad=True)
    g = torch.tensor(gt)
    np.testing.assert_allclose(
        interval_iou_torch(p, g).detach().numpy(), interval_iou(pred, gt), atol=1e-12
    )
    assert mse_torch(p, g).item() == pytest.approx(mse(pred, gt))
    assert false_safe_torch(p, g).item() == pytest.approx(false_safe(pred, gt))
    assert false_unsafe_torch(p, g).item() == pytest.approx(false_unsafe(pred, gt))
    loss = 0.2 * (1 - interval_iou_torch(p, g).mean()) + 0.8 * mse_torch(p, g)
    loss.backward()
    assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0
    # float32 works too (what training uses)
    iou32 = interval_iou_torch(p.detach().float(), g.float())
    assert iou32.dtype == torch.float32
    np.testing.assert_allclose(iou32.numpy(), interval_iou(pred, gt), atol=1e-5)


def test_per_sample_metrics_match_region_metrics_row_by_row():
    from vopdata.labels.metrics import per_sample_metrics

    rng = np.random.default_rng(3)
    lo = rng.uniform(0, 3, (40, 12, 1))
    pred = np.concatenate([lo, lo + rng.uniform(-0.5, 2, lo.shape)], axis=-1)  # some empty
    gt = np.concatenate([lo * 0.8, lo + rng.uniform(-0.5, 2, lo.shape)], axis=-1)
    pred[3] = 0.0  # nothing predicted safe: FS is 0
    gt[5] = 0.0  # nothing truly safe: FU is 0
    fast = per_sample_metrics(pred, gt)
    for i in range(len(pred)):
        slow = region_metrics(pred[i], gt[i])
        for k in ("iou", "mse", "fs", "fu"):
            assert fast[k][i] == pytest.approx(slow[k], abs=1e-12), (i, k)
    assert fast["fs"][3] == 0.0 and fast["fu"][5] == 0.0
