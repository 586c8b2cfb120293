"""The history stride: T frames K samples apart, read from (T - 1) * K + 1 consecutive samples."""

from __future__ import annotations

import pytest
import torch
from train.vopsynth import tiny_config, write_dataset

from vopdata.errors import ConfigError
from vopdata.export import export_model
from vopdata.models import vopnet
from vopdata.models.runtime import load_exported, load_predictor
from vopdata.train import expand_paths, split_shards, train
from vopdata.train.config import TrainConfig

BEAMS, DIRECTIONS, T, K = 36, 24, 3, 4
SPAN = (T - 1) * K + 1


def _pair(**kw):
    """A stride-K model and a stride-1 model with the same weights, in eval mode."""
    torch.manual_seed(0)
    strided = vopnet(beams=BEAMS, history=T, directions=DIRECTIONS, history_stride=K, **kw)
    plain = vopnet(beams=BEAMS, history=T, directions=DIRECTIONS, **kw)
    plain.load_state_dict(strided.state_dict())
    return strided.eval(), plain.eval()


def _odom(b: int, n: int) -> torch.Tensor:
    t = torch.arange(n, dtype=torch.float32)
    return torch.stack([0.03 * t, 0.01 * t, 0.02 * t], dim=-1).expand(b, n, 3).contiguous()


@pytest.mark.parametrize("ego", [False, True])
def test_the_network_sees_every_kth_sample_ending_at_the_current_one(ego: bool) -> None:
    strided, plain = _pair(ego_motion=ego)
    assert (strided.history, strided.frames, strided.history_stride) == (SPAN, T, K)
    x = torch.rand(2, SPAN, BEAMS, generator=torch.Generator().manual_seed(1)) * 12.0
    odom = _odom(2, SPAN) if ego else None
    with torch.no_grad():
        got = strided(x, odom)
        want = plain(x[:, ::K], None if odom is None else odom[:, ::K])
        # The samples between the seen frames change nothing; the current one does (logits:
        # an untrained head's outputs hardly move).
        raw = strided.logits(x, odom)
        y = x.clone()
        y[:, 1:K] = 0.5
        assert torch.equal(strided.logits(y, odom), raw)
        y[:, -1] = 0.5
        assert not torch.equal(strided.logits(y, odom), raw)
    assert torch.equal(got, want)
    with pytest.raises(ValueError, match=rf"\(B, {SPAN}, {BEAMS}\)"):
        strided(x[:, :T], None if odom is None else odom[:, :T])


def test_exports_take_the_whole_span(tmp_path) -> None:
    strided, _ = _pair(ego_motion=True)
    x = torch.rand(2, SPAN, BEAMS, generator=torch.Generator().manual_seed(2)) * 12.0
    odom = _odom(2, SPAN)
    with torch.no_grad():
        eager = strided(x, odom)
    for path in export_model(strided, tmp_path / "s.ts", format="export"):
        net, meta = load_exported(path)
        assert meta["T"] == SPAN and meta["history_stride"] == K
        assert meta["inputs"]["scans"]["shape"] == ["B", SPAN, BEAMS]
        torch.testing.assert_close(net(x, odom), eager, atol=1e-5, rtol=0)
        assert load_predictor(path).history == SPAN


def test_config_names_a_bad_stride() -> None:
    assert TrainConfig(history=5, history_stride=4).span == 17
    for bad in (0, 17, 2.0, True):
        with pytest.raises(ConfigError, match="history_stride"):
            TrainConfig(history_stride=bad)
    with pytest.raises(ConfigError, match="'history_stride'"):
        TrainConfig(model={"history_stride": 2})
    with pytest.raises(ConfigError, match="history_stride"):
        vopnet(history_stride=0)


def test_a_strided_run_trains_on_the_span_and_its_checkpoint_asks_for_it(tmp_path) -> None:
    data = write_dataset(tmp_path / "ds", shards=3)
    split = split_shards(expand_paths([data]), val_fraction=0.34, seed=0)
    cfg = tiny_config(max_steps=2, eval_every=2, ckpt_every=2, history=T, history_stride=K)
    res = train(cfg, split, tmp_path / "r", verbose=False)
    assert res.step == 2
    pred = load_predictor(tmp_path / "r" / "last.pt")
    assert pred.history == SPAN and pred.module.frames == T
