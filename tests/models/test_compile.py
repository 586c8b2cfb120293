"""torch.compile (what `vopdata train --compile` uses) gives the eager numbers to float
tolerance: outputs and every gradient of one training step. vopnet-static holds the whole of
the paper's network (its ``logits``) plus the prior, so one compile covers both (a compile
costs ~70 s on a cold inductor cache, so this runs only with VOPDATA_COMPILE_TEST=1;
bench/bench_model_step.py --compare measures the speed and checks the same tolerance)."""

from __future__ import annotations

import os

import pytest
import torch
from train.vopsynth import TINY_MODEL

from vopdata.models import build_named
from vopdata.records import LabelMeta
from vopdata.train.loss import vop_loss


@pytest.mark.skipif(
    os.environ.get("VOPDATA_COMPILE_TEST") != "1", reason="set VOPDATA_COMPILE_TEST=1 (~70 s)"
)
def test_compiled_step_matches_eager() -> None:
    meta = LabelMeta(config_id="t", directions=24, v_max=4.5, horizon=2.0, robot_radius=0.3)
    torch.manual_seed(0)
    model = build_named(
        "vopnet-static", label_meta=meta, beams=36, history=3, directions=24, **TINY_MODEL
    ).train()
    gen = torch.Generator().manual_seed(1)
    x = torch.rand(16, 3, 36, generator=gen) * 10
    hi = torch.rand(16, 24, generator=gen) * 4.5
    target = torch.stack([hi * 0.5, hi], dim=-1)
    # A non-trivial model: the zeroed last layer of vopnet-static gets weights first.
    with torch.no_grad():
        model.decoder[-1].weight.normal_(0.0, 0.05, generator=gen)

    def step(net):
        model.zero_grad(set_to_none=True)
        pred = net(x)
        vop_loss(pred, target).backward()
        return pred.detach(), [p.grad.clone() for p in model.parameters()]

    state = {k: v.clone() for k, v in model.state_dict().items()}
    eager, g_eager = step(model)
    model.load_state_dict(state)  # the BatchNorm running stats moved; start both alike
    compiled, g_comp = step(torch.compile(model))
    assert eager[..., 1].std() > 0.3  # a model whose outputs vary, not a constant
    torch.testing.assert_close(compiled, eager, atol=1e-5, rtol=1e-5)
    for a, b in zip(g_comp, g_eager, strict=True):
        torch.testing.assert_close(a, b, atol=1e-5, rtol=1e-4)


@pytest.mark.skipif(
    os.environ.get("VOPDATA_COMPILE_TEST") != "1", reason="set VOPDATA_COMPILE_TEST=1 (~70 s)"
)
def test_train_compile_runs_and_records_it(tmp_path) -> None:
    from train.vopsynth import tiny_config, write_dataset

    from vopdata.models import read_checkpoint
    from vopdata.train import expand_paths, split_shards, train

    data = write_dataset(tmp_path / "ds", shards=2, envs=2, steps=20)
    split = split_shards(expand_paths([data]), val_fraction=0.5, seed=0)
    cfg = tiny_config(max_steps=2, compile=True, model_name="vopnet-static")
    assert train(cfg, split, tmp_path / "run", verbose=False).step == 2
    ckpt = read_checkpoint(tmp_path / "run" / "last.pt")
    assert ckpt["train_config"]["compile"] is True
    assert not any(k.startswith("_orig_mod.") for k in ckpt["model_state"])
