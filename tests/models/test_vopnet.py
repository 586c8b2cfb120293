"""VOP-Net: shapes, output constraints, preprocessing, circular padding, training, save/load."""

from __future__ import annotations

import io
import json
import math
import re
import sys

import numpy as np
import pytest
import torch

from vopdata.errors import ConfigError
from vopdata.models import (
    DEFAULT_ARCH,
    InvertedResidual,
    VOPNet,
    VOPNetConfig,
    preprocess_scans,
    vopnet,
)
from vopdata.train.loss import vop_loss


def _scans(b: int, t: int, n: int, seed: int = 0, range_max: float = 10.0) -> torch.Tensor:
    """(B, T, N) ranges with no-return (inf, NaN, beyond range) and garbage (negative) beams."""
    gen = torch.Generator().manual_seed(seed)
    x = torch.rand(b, t, n, generator=gen) * range_max * 1.2  # (B, T, N), some beyond range
    x[0, 0, 0] = float("inf")
    x[-1, -1, n // 2] = float("nan")
    x[0, -1, 1] = -1.0
    x[-1, 0, -1] = float("-inf")
    return x


def _randomise(model: VOPNet, seed: int = 0) -> VOPNet:
    """Gives BatchNorm statistics and the decoder real spread, so outputs are far from constant."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for m in model.modules():
            if isinstance(m, (torch.nn.BatchNorm1d, torch.nn.BatchNorm2d)):
                m.running_mean.copy_(torch.randn(m.num_features, generator=gen) * 0.2)
                m.running_var.copy_(torch.rand(m.num_features, generator=gen) + 0.5)
            if isinstance(m, torch.nn.Linear):
                m.weight.copy_(torch.randn(m.weight.shape, generator=gen) / m.in_features**0.5)
    return model


def _check_intervals(y: torch.Tensor, v_max: float) -> None:
    assert y.dtype == torch.float32
    assert torch.isfinite(y).all()
    assert (y[..., 0] >= 0).all()
    assert (y[..., 0] <= y[..., 1]).all()
    assert (y[..., 1] <= v_max).all()


@pytest.mark.parametrize(
    ("beams", "directions", "history"),
    [(360, 360, 5), (40, 360, 5), (360, 72, 1), (101, 90, 3)],
)
def test_shapes_and_constraints(beams: int, directions: int, history: int) -> None:
    torch.manual_seed(0)
    model = _randomise(vopnet(beams=beams, history=history, directions=directions)).eval()
    y = model(_scans(3, history, beams))
    assert y.shape == (3, directions, 2)
    _check_intervals(y, 4.5)
    assert y[..., 1].std() > 0.01  # not a constant function of nothing


def test_constraints_hold_exactly_when_saturated() -> None:
    """Huge logits drive sigmoid to exactly 0 or 1; the ordering must still hold."""
    model = vopnet(beams=40, history=2, directions=8, v_max=3.3).eval()
    last = model.decoder[-1]
    with torch.no_grad():
        last.weight.zero_()
        # logits (a, b) per direction, v_hi = v_max*sigmoid(b), v_lo = v_hi*sigmoid(a).
        last.bias.copy_(
            torch.tensor([200.0, 200.0, -200.0, -200.0, 200.0, -200.0, -200.0, 200.0] * 2)
        )
    with torch.no_grad():
        y = model(_scans(2, 2, 40))
    _check_intervals(y, 3.3)
    v_max = torch.tensor(3.3)  # float32, as the output is compared
    assert torch.equal(y[0, 0], torch.stack([v_max, v_max]))  # lo == hi == v_max exactly
    assert torch.equal(y[0, 1], torch.zeros(2))  # empty interval exactly at 0
    assert torch.equal(y[0, 2], torch.zeros(2))  # v_hi = 0 forces v_lo = 0
    assert torch.equal(y[0, 3], torch.tensor([0.0, 3.3]))


def test_single_frame_has_zero_temporal_channel() -> None:
    x = _scans(2, 1, 60)
    channels = preprocess_scans(x, 10.0)  # (B, 3, 1, N)
    assert channels.shape == (2, 3, 1, 60)
    assert torch.equal(channels[:, 2], torch.zeros(2, 1, 60))
    model = vopnet(beams=60, history=1, directions=60).eval()
    _check_intervals(model(x), 4.5)


def test_preprocessing_matches_slow_obvious_path() -> None:
    x = _scans(2, 3, 17)
    fast = preprocess_scans(x, 10.0).numpy()  # (B, 3, T, N)
    raw = x.numpy().astype(np.float64)
    b, t, n = raw.shape
    slow = np.zeros((b, 3, t, n))
    for i in range(b):
        for k in range(t):
            for j in range(n):
                r = raw[i, k, j]
                r = 10.0 if not math.isfinite(r) else min(max(r, 0.0), 10.0)
                slow[i, 0, k, j] = r / 10.0
    for j in range(n):
        slow[:, 1, :, j] = slow[:, 0, :, j] - slow[:, 0, :, j - 1]  # j - 1 = -1 wraps
    for k in range(1, t):
        slow[:, 2, k] = slow[:, 0, k] - slow[:, 0, k - 1]
    np.testing.assert_allclose(fast, slow, atol=1e-6)
    assert fast[0, 0, 0, 0] == 1.0  # +inf is "no return" = range_max
    assert fast[0, 0, -1, 1] == 0.0  # negative garbage clipped to 0


def _paper_temporal(x: torch.Tensor, range_max: float) -> torch.Tensor:
    """The paper's temporal channel as first written, before the gain: x[t] - x[t-1], 0 at t=0."""
    r = torch.where(torch.isfinite(x), x, torch.full_like(x, range_max))
    r = torch.clamp(r, 0.0, range_max) / range_max
    return torch.cat([torch.zeros_like(r[:, :1]), r[:, 1:] - r[:, :-1]], dim=1)


def test_unit_temporal_gain_is_the_paper_channel_bit_for_bit() -> None:
    x = _scans(3, 5, 64, seed=4)
    channels = preprocess_scans(x, 10.0)  # (B, 3, T, N), default gain 1
    assert torch.equal(channels[:, 2], _paper_temporal(x, 10.0))
    assert torch.equal(channels, preprocess_scans(x, 10.0, temporal_gain=1.0))


def test_temporal_gain_scales_motion_and_clips_occlusion_edges() -> None:
    # A point closing at 1 m/s over one 50 Hz frame (2 cm) and a 4 m occlusion jump.
    x = torch.full((1, 2, 8), 5.0)
    x[0, 1, 0] = 5.0 - 0.02
    x[0, 1, 1] = 1.0
    x[0, 1, 2] = float("inf")  # 5 m -> no return: +0.5 before the gain
    t = preprocess_scans(x, 10.0, temporal_gain=100.0)[0, 2, 1]  # (N,) current frame
    assert t[0].item() == pytest.approx(-0.2, abs=1e-5)  # 100 * (-0.002)
    assert t[1].item() == -1.0 and t[2].item() == 1.0  # clipped at +-1
    assert torch.equal(t[3:], torch.zeros(5))
    # The network reads it: the same scans give different outputs at another gain.
    a = _randomise(vopnet(beams=8, directions=8, history=2)).eval()
    b = _randomise(vopnet(beams=8, directions=8, history=2, temporal_gain=100.0)).eval()
    assert not torch.equal(a(x), b(x))
    _check_intervals(b(x), 4.5)


def test_scripted_model_keeps_the_temporal_gain() -> None:
    model = _randomise(vopnet(beams=40, directions=36, history=3, temporal_gain=50.0)).eval()
    x = _scans(2, 3, 40, seed=2)
    scripted = torch.jit.script(model)
    assert torch.equal(scripted(x), model(x))


@pytest.mark.parametrize("shift", [1, 7, 36])
def test_rolling_the_scan_rolls_preprocessing_exactly(shift: int) -> None:
    x = _scans(2, 4, 72)
    rolled = preprocess_scans(torch.roll(x, shift, -1), 10.0)
    assert torch.equal(rolled, torch.roll(preprocess_scans(x, 10.0), shift, -1))


@pytest.mark.parametrize("stem_stride", [1, 2, 4])
def test_first_layer_is_equivariant_to_rolls(stem_stride: int) -> None:
    """Circular padding: rolling the input by k*stride beams rolls the stem output by k."""
    torch.manual_seed(0)
    model = vopnet(beams=72, history=3, directions=72, stem_stride=stem_stride).eval()
    stem = model.features[0]
    x = preprocess_scans(_scans(2, 3, 72), 10.0)  # (B, 3, T, N)
    out = stem(x)
    assert out.shape[-1] == 72 // stem_stride
    for k in (1, 5):
        rolled = stem(torch.roll(x, k * stem_stride, -1))
        torch.testing.assert_close(rolled, torch.roll(out, k, -1), atol=1e-6, rtol=0)
    # Zero padding would break this at the seam; make sure the test could fail.
    zero_padded = torch.nn.functional.conv2d(
        x, stem[1].weight, stride=(1, stem_stride), padding=(1, stem[1].weight.shape[-1] // 2)
    )
    seam = torch.nn.functional.conv2d(
        torch.roll(x, stem_stride, -1),
        stem[1].weight,
        stride=(1, stem_stride),
        padding=(1, stem[1].weight.shape[-1] // 2),
    )
    assert not torch.allclose(seam, torch.roll(zero_padded, 1, -1), atol=1e-6)


def test_architecture_table_builds_one_block_per_repeat() -> None:
    model = vopnet(arch=((1, 16, 2, 1), (2, 24, 3, 2)))
    blocks = [m for m in model.features if isinstance(m, InvertedResidual)]
    assert len(blocks) == 5
    assert [b.use_residual for b in blocks] == [True, True, False, True, True]
    default = [m for m in vopnet().features if isinstance(m, InvertedResidual)]
    assert len(default) == sum(row[2] for row in DEFAULT_ARCH)


def test_documented_size_is_the_real_size() -> None:
    """The module docstring quotes the parameter count and FLOPs; keep them true."""
    from torch.utils.flop_counter import FlopCounterMode

    module_doc = sys.modules[VOPNet.__module__].__doc__
    match = re.search(r"\*\*([\d,]+) parameters, ([\d.]+) MFLOPs per sample\*\*", module_doc)
    assert match, "size sentence missing from the vopnet module docstring"
    model = vopnet().eval()
    params = sum(p.numel() for p in model.parameters())
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(torch.rand(1, 5, 360))
    assert int(match.group(1).replace(",", "")) == params
    assert float(match.group(2)) == pytest.approx(counter.get_total_flops() / 1e6, abs=0.01)


def test_one_training_step_changes_every_weight_and_lowers_the_loss() -> None:
    torch.manual_seed(0)
    model = vopnet(beams=64, history=3, directions=32).train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    x = _scans(8, 3, 64)
    hi = torch.rand(8, 32) * 4.5
    target = torch.stack([hi * 0.3, hi], -1)  # (B, d, 2)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    loss0 = vop_loss(model(x), target)
    assert torch.isfinite(loss0)
    opt.zero_grad()
    loss0.backward()
    opt.step()
    after = model.state_dict()
    for name, _ in model.named_parameters():
        assert not torch.equal(before[name], after[name]), f"{name} did not move"
    assert not torch.equal(before["features.0.2.running_mean"], after["features.0.2.running_mean"])
    for _ in range(3):
        opt.zero_grad()
        loss = vop_loss(model(x), target)
        loss.backward()
        opt.step()
    with torch.no_grad():
        assert float(vop_loss(model(x), target)) < float(loss0)


def test_state_dict_round_trip_restores_outputs_exactly() -> None:
    torch.manual_seed(1)
    model = _randomise(vopnet(beams=90, history=5, directions=45, ego_motion=True)).eval()
    x = _scans(2, 5, 90)
    odom = torch.randn(2, 5, 3) * 0.2
    buf = io.BytesIO()
    torch.save({"model_config": model.config.to_dict(), "model_state": model.state_dict()}, buf)
    buf.seek(0)
    ckpt = torch.load(buf, weights_only=True)
    cfg = VOPNetConfig.from_dict(json.loads(json.dumps(ckpt["model_config"])))
    assert cfg == model.config
    clone = VOPNet(cfg)
    clone.load_state_dict(ckpt["model_state"])
    clone.eval()
    assert torch.equal(clone(x, odom=odom), model(x, odom=odom))


def test_config_round_trip_and_validation() -> None:
    cfg = vopnet(beams=40, directions=360, history=1, width=0.5).config
    assert VOPNetConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ConfigError, match="beams"):
        vopnet(beams=0)
    with pytest.raises(ConfigError, match="v_max"):
        vopnet(v_max=float("nan"))
    with pytest.raises(ConfigError, match="arch"):
        vopnet(arch=((4, 24, 1, 3),))
    with pytest.raises(ConfigError, match="unknown argument.*colour"):
        vopnet(colour="red")
    with pytest.raises(ConfigError, match="unknown field.*depth"):
        VOPNetConfig.from_dict({"depth": 3})
    with pytest.raises(ConfigError, match="temporal_kernel"):
        vopnet(temporal_kernel=2)
    for bad in (0.0, -1.0, float("inf")):
        with pytest.raises(ConfigError, match="temporal_gain"):
            vopnet(temporal_gain=bad)


def test_bad_input_shapes_are_named() -> None:
    model = vopnet(beams=40, history=2, directions=8).eval()
    with pytest.raises(ValueError, match=r"scans: expected shape \(B, 2, 40\)"):
        model(torch.zeros(1, 3, 40))
    with pytest.raises(ValueError, match="ego_motion=False"):
        model(torch.zeros(1, 2, 40), odom=torch.zeros(1, 2, 3))
    ego = vopnet(beams=40, history=2, directions=8, ego_motion=True).eval()
    with pytest.raises(ValueError, match="needs odom"):
        ego(torch.zeros(1, 2, 40))
    with pytest.raises(ValueError, match=r"odom: expected shape \(B, 2, 3\)"):
        ego(torch.zeros(1, 2, 40), odom=torch.zeros(1, 2, 2))
