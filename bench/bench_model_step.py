"""VOP-Net training throughput: forward + backward + AdamW step, batch 256, 2 threads.

Prints wall-clock samples/s as the median of ``--repeats`` timed windows of ``--steps`` steps
each, for the default model (baseline) and the variants the trainer can pick (T = 1,
ego-motion), at each thread count of ``--threads`` (default 2, then 1 for reference: on a
shared 2-core machine two OpenMP threads can be slower than one). The trainer compares its
data loader's samples/s against the default row. ``--size`` also prints the parameter count
and FLOPs per sample (FlopCounterMode, batch 1).

``--compare`` times the eager step against the optimised one (``torch.compile`` of the model,
inductor on CPU; what ``vopdata train --compile`` uses) in the same run, for the paper's model
and ``vopnet-static``, and checks that both give the same numbers to float tolerance (outputs
and weights after the timed steps, from the same initial weights and batches). On one core::

    taskset -c 0 python bench/bench_model_step.py --compare --threads 1

``--prior`` times ``vopnet-static``'s eager step with the dense reference prior against the
windowed one (docs/model.md) in the same run, on real scans with ``--data DIR``::

    taskset -c 0 python bench/bench_model_step.py --prior --threads 1 --batch 128 --data DIR

    python bench/bench_model_step.py [--batch 256] [--threads 2,1] [--steps 10] [--repeats 3] [--size]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from vopdata.models import build_named, vopnet
from vopdata.records import LabelMeta
from vopdata.train.loss import vop_loss


def model_size(**kwargs) -> tuple[int, int]:
    """(parameter count, FLOPs per sample at batch 1 in eval mode)."""
    model = vopnet(**kwargs).eval()
    cfg = model.config
    args = [torch.rand(1, cfg.history, cfg.beams) * cfg.range_max]
    if cfg.ego_motion:
        args.append(torch.zeros(1, cfg.history, 3))
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        model(*args)
    return sum(p.numel() for p in model.parameters()), int(counter.get_total_flops())


def timed_rates(step, batch: int, steps: int, repeats: int) -> list[float]:
    """Samples/s of ``repeats`` timed windows of ``steps`` calls of ``step``."""
    rates = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        rates.append(batch * steps / (time.perf_counter() - t0))
    return rates


def samples_per_s(batch: int, steps: int, repeats: int, **kwargs) -> list[float]:
    torch.manual_seed(0)
    model = vopnet(**kwargs).train()
    cfg = model.config
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)
    scans = torch.rand(batch, cfg.history, cfg.beams) * cfg.range_max  # (B, T, N)
    odom = torch.randn(batch, cfg.history, 3) * 0.2 if cfg.ego_motion else None
    hi = torch.rand(batch, cfg.directions) * cfg.v_max
    target = torch.stack([hi * torch.rand_like(hi), hi], dim=-1)  # (B, d, 2)

    def step() -> None:
        opt.zero_grad(set_to_none=True)
        loss = vop_loss(model(scans, odom=odom), target)
        loss.backward()
        opt.step()

    for _ in range(3):
        step()
    return timed_rates(step, batch, steps, repeats)


def compare_compiled(name: str, batch: int, steps: int, repeats: int) -> dict[str, float]:
    """Eager against ``torch.compile`` train steps of model ``name`` (same weights, batches).

    The numbers are compared on the first step, from the same initial weights: the outputs
    and every gradient. (Weights after many AdamW steps are no test: Adam scales a gradient's
    rounding noise up to a full ``lr`` step where the gradient is near zero.)

    Returns:
        eager and compiled median samples/s, the warm-up (compile) seconds, and the largest
        absolute differences of the first step's outputs (m/s) and gradients.
    """
    meta = LabelMeta(config_id="bench", directions=360, v_max=4.5, horizon=2.0, robot_radius=0.3)
    gen = torch.Generator().manual_seed(0)
    scans = torch.rand(batch, 5, 360, generator=gen) * 10.0  # (B, T, N)
    hi = torch.rand(batch, 360, generator=gen) * 4.5
    target = torch.stack([hi * torch.rand(hi.shape, generator=gen), hi], dim=-1)  # (B, d, 2)
    out: dict[str, float] = {}
    first: dict[str, tuple[torch.Tensor, list[torch.Tensor]]] = {}
    for mode in ("eager", "compiled"):
        torch.manual_seed(0)
        model = build_named(name, label_meta=meta).train()
        opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)
        net = torch.compile(model) if mode == "compiled" else model

        def step(net=net, opt=opt) -> torch.Tensor:
            opt.zero_grad(set_to_none=True)
            pred = net(scans)
            vop_loss(pred, target).backward()
            return pred.detach()

        t0 = time.perf_counter()
        pred = step()  # the first compiled calls build the forward and backward kernels
        out[f"{mode}_warmup_s"] = time.perf_counter() - t0
        first[mode] = (pred, [p.grad.detach().clone() for p in model.parameters()])
        opt.step()
        step()
        opt.step()
        out[mode] = statistics.median(
            timed_rates(lambda step=step, opt=opt: (step(), opt.step()), batch, steps, repeats)
        )
    (pe, ge), (pc, gc) = first["eager"], first["compiled"]
    out["max_abs_output_diff"] = float((pe - pc).abs().max())
    out["max_abs_grad_diff"] = max(float((a - b).abs().max()) for a, b in zip(ge, gc, strict=True))
    return out


def bench_scans(batch: int, data: str | None) -> torch.Tensor:
    """(B, 5, 360) scans: evenly spaced samples of ``data`` (labelled shards), else synthetic.

    The prior's cost depends on how many returns lie near the robot, so uniform random ranges
    (a return within r_A in nearly every sample) are no fair input. The synthetic scans have
    returns at 1-10 m with 5 % of beams at 0.35-1.0 m (inside the prior's window edge).
    """
    if data is not None:
        from vopdata.io import load_samples
        from vopdata.train.data import choose_label_set, expand_paths, make_train_arrays

        arr = load_samples(expand_paths([data], what="--data"), history=5)
        d = make_train_arrays(arr, choose_label_set(arr, None, "--data"), ego_motion=False)
        idx = torch.linspace(0, len(d) - 1, batch).round().long()
        return d.gather(idx)[0]
    gen = torch.Generator().manual_seed(0)
    scans = 1.0 + torch.rand(batch, 5, 360, generator=gen) * 9.0
    near = torch.rand(batch, 5, 360, generator=gen) < 0.05
    return torch.where(near, 0.35 + 0.65 * torch.rand(batch, 5, 360, generator=gen), scans)


def compare_prior(scans: torch.Tensor, steps: int, repeats: int) -> dict[str, float]:
    """vopnet-static's eager train step with the dense reference prior against the windowed one.

    Both from the same weights on the same batch; the first step's outputs must be equal bit
    for bit (the windowed prior computes the same pair values and takes the same minimum).
    """
    import importlib

    # The module, not the function of the same name that vopdata.models re-exports.
    sp = importlib.import_module("vopdata.models.static_prior")

    meta = LabelMeta(config_id="bench", directions=360, v_max=4.5, horizon=2.0, robot_radius=0.3)
    batch = scans.shape[0]
    gen = torch.Generator().manual_seed(1)
    hi = torch.rand(batch, 360, generator=gen) * 4.5
    target = torch.stack([hi * torch.rand(hi.shape, generator=gen), hi], dim=-1)  # (B, d, 2)
    windowed = sp.static_prior
    out: dict[str, float] = {}
    first = {}

    def dense(*args, **_tables):  # prior() also passes its tables, which dense needs not
        return sp.static_prior_dense(*args)

    try:
        for mode, fn in (("dense", dense), ("windowed", windowed)):
            sp.static_prior = fn  # what StaticPriorVOPNet.prior calls
            torch.manual_seed(0)
            model = build_named("vopnet-static", label_meta=meta).train()
            opt = torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=1e-4)

            def step(model=model, opt=opt) -> torch.Tensor:
                opt.zero_grad(set_to_none=True)
                pred = model(scans)
                vop_loss(pred, target).backward()
                opt.step()
                return pred.detach()

            first[mode] = step()
            t0 = time.perf_counter()
            prior = model.prior(scans)  # the prior alone, once
            out[f"{mode}_prior_ms"] = 1e3 * (time.perf_counter() - t0)
            out[f"{mode}_prior"] = prior
            out[mode] = statistics.median(timed_rates(step, batch, steps, repeats))
    finally:
        sp.static_prior = windowed
    out["equal"] = bool(
        torch.equal(first["dense"], first["windowed"])
        and torch.equal(out.pop("dense_prior"), out.pop("windowed_prior"))
    )
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=256)
    parser.add_argument("--threads", default="2,1", help="comma-separated thread counts")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--size", action="store_true", help="also print params and FLOPs")
    parser.add_argument(
        "--compare",
        action="store_true",
        help="only time eager against torch.compile steps (and check their numbers agree)",
    )
    parser.add_argument(
        "--prior",
        action="store_true",
        help="only time vopnet-static's eager step with the dense reference prior against "
        "the windowed one (and check their outputs are equal bit for bit)",
    )
    parser.add_argument("--data", default=None, help="labelled shards for --prior's scans")
    args = parser.parse_args()
    threads = [int(t) for t in args.threads.split(",")]
    if args.prior:
        scans = bench_scans(args.batch, args.data)
        print(
            f"vopnet-static train step (fwd+bwd+AdamW), batch {args.batch}, eager, scans from "
            f"{args.data or 'the synthetic mix'}, {args.steps} steps x {args.repeats} repeats, "
            "median samples/s"
        )
        for n_threads in threads:
            torch.set_num_threads(n_threads)
            r = compare_prior(scans, args.steps, args.repeats)
            print(
                f"threads {n_threads}  dense prior {r['dense']:6.0f}  windowed {r['windowed']:6.0f}"
                f"  ratio {r['windowed'] / r['dense']:.2f}  (prior alone: "
                f"{r['dense_prior_ms']:.0f} ms -> {r['windowed_prior_ms']:.0f} ms; outputs "
                f"{'equal bit for bit' if r['equal'] else 'DIFFER'})",
                flush=True,
            )
        return
    if args.compare:
        print(
            f"train step (fwd+bwd+AdamW), batch {args.batch}, N = d = 360, T = 5, torch "
            f"{torch.__version__}, {args.steps} steps x {args.repeats} repeats, median samples/s"
        )
        for n_threads in threads:
            torch.set_num_threads(n_threads)
            for name in ("vopnet", "vopnet-static"):
                r = compare_compiled(name, args.batch, args.steps, args.repeats)
                print(
                    f"{name:<14} threads {n_threads}  eager {r['eager']:6.0f}  compiled "
                    f"{r['compiled']:6.0f}  ratio {r['compiled'] / r['eager']:.2f}  (compile "
                    f"{r['compiled_warmup_s']:.0f} s; first step: max |d output| "
                    f"{r['max_abs_output_diff']:.1e} m/s, max |d grad| {r['max_abs_grad_diff']:.1e})",
                    flush=True,
                )
        return

    variants = {
        "default T=5 (baseline)": {},
        "T=1 (baseline 1)": {"history": 1},
        "ego_motion T=5": {"ego_motion": True},
    }
    print(
        f"VOP-Net train step (fwd+bwd+AdamW), batch {args.batch}, torch {torch.__version__}, "
        f"{args.steps} steps x {args.repeats} repeats (median samples/s, wall clock)"
    )
    print(f"{'variant':<24} {'threads':>7} {'samples/s':>10}   per-repeat")
    for n_threads in threads:
        torch.set_num_threads(n_threads)
        for name, kwargs in variants.items():
            rates = samples_per_s(args.batch, args.steps, args.repeats, **kwargs)
            each = " ".join(f"{r:.0f}" for r in rates)
            print(
                f"{name:<24} {n_threads:7d} {statistics.median(rates):10.0f}   {each}", flush=True
            )
    if args.size:
        for name, kwargs in variants.items():
            params, flops = model_size(**kwargs)
            print(f"size {name:<24} params {params}  FLOPs/sample {flops} ({flops / 1e6:.2f} M)")


if __name__ == "__main__":
    main()
