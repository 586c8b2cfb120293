"""Does a trained VOP-Net use its history? Issue 16's "make the history pay" diagnostics.

For each checkpoint (a ``vopdata train`` run's ``best.pt``) on labelled test shards::

    python bench/analyse_history.py runs/model_study/runs/*/best.pt runs/model_study/data/test

it prints, on evenly spaced test samples (``--max-samples``, default 8192):

* **history frozen**: IoU and MSE where the nearest obstacle moves and where it is static,
  as trained and with every previous frame replaced by the current one (so the temporal
  channel reads 0 and ego-motion warps nothing). The difference is what the history is worth
  to that model; for a model that ignores it, the two agree. T = 1 models are skipped there.
* **frame attention**: the orthogonal attention's per-frame weight (sigmoid of the frame
  MLP, mean over channels and samples) for each frame, oldest first, on moving-obstacle
  samples. Flat weights mean the attention does not tell the frames apart.
* **input share**: each input channel's share of the stem's input signal, ``|W_c| * rms(x_c)``
  over the three channels (range, tangential, temporal), with ``|W_c|`` the Frobenius norm of
  the stem conv's weights on channel c and ``rms(x_c)`` that channel's RMS on moving-obstacle
  samples: how loud the temporal channel is at the first layer, after training.

No timing here: it is an analysis, run once on a finished study.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import torch

from vopdata.errors import VopdataError


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("paths", nargs="+", type=Path, help="CKPT [CKPT ...] DATA (DATA last)")
    p.add_argument("--max-samples", type=int, default=8192,
                   help="evenly spaced labelled test samples (default 8192)")  # fmt: skip
    p.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = p.parse_args(argv)
    if len(args.paths) < 2:
        p.error("needs at least one CKPT and then DATA")
    if args.max_samples < 1:
        p.error("--max-samples: must be >= 1")
    return args


def frozen(data, idx: torch.Tensor):
    """``data`` restricted to ``idx`` with every history row set to the sample's current row."""
    hist = data.history[idx]  # (n, T) rows, oldest first
    return dataclasses.replace(
        data,
        history=hist[:, -1:].expand_as(hist).contiguous(),
        labels=data.labels[idx],
        rows=data.rows[idx],
    )


def frame_weights(module, data, idx: torch.Tensor, batch: int = 512) -> np.ndarray:
    """(n, T) per-frame attention weights, mean over channels, of the trained module."""
    att = module.attention
    got: list[torch.Tensor] = []

    def hook(_m, inputs):
        x = inputs[0]  # (b, C, T, N') features entering the attention
        got.append(torch.sigmoid(att.frame(x.mean(dim=3))).mean(dim=1).float())  # (b, T)

    handle = att.register_forward_pre_hook(hook)
    try:
        with torch.no_grad():
            for s in range(0, idx.numel(), batch):
                scans, _, odom = data.gather(idx[s : s + batch])
                module(scans) if odom is None else module(scans, odom)
    finally:
        handle.remove()
    return torch.cat(got).numpy()


def input_share(module, data, idx: torch.Tensor) -> list[float]:
    """Share of range, tangential and temporal channels in the stem's input signal."""
    from vopdata.models import preprocess_scans

    scans, _, odom = data.gather(idx)
    odom = odom if module.ego_motion else None
    x = preprocess_scans(scans, module.range_max, odom, module.temporal_gain)
    rms = x.pow(2).mean(dim=(0, 2, 3)).sqrt()  # (3,) per channel
    conv = next(m for m in module.features[0] if isinstance(m, torch.nn.Conv2d))
    w = conv.weight.detach().float().pow(2).sum(dim=(0, 2, 3)).sqrt()  # (3,)
    loud = (w * rms).tolist()
    return [v / sum(loud) for v in loud]


def analyse(ckpt: Path, data_dir: Path, max_samples: int) -> dict:
    """The three diagnostics of one checkpoint (see the module docstring)."""
    from vopdata.evaluate.core import sample_context
    from vopdata.io import load_samples
    from vopdata.labels.metrics import region_metrics
    from vopdata.models.runtime import load_predictor, predict
    from vopdata.train.data import expand_paths, make_train_arrays

    pred = load_predictor(str(ckpt), map_location=torch.device("cpu"))
    if pred.source != "checkpoint":
        raise SystemExit(f"{ckpt}: needs a training checkpoint (.pt from `vopdata train`)")
    module = pred.module.eval()
    t = pred.history
    arr = load_samples(expand_paths([data_dir], what="DATA"), history=t, label_set=pred.label_set)
    data = make_train_arrays(arr, pred.label_set, ego_motion=pred.ego_motion, history=t)
    idx = torch.linspace(0, len(data) - 1, min(max_samples, len(data))).round().long()
    rows = data.rows[idx].numpy()
    meta = arr.label_meta[pred.label_set]
    ctx = sample_context(arr, rows, meta.robot_radius)
    moving = ctx["dominant_moving"]
    static = ~moving & ctx["has_obstacles"]
    gt = data.labels[idx].numpy()

    def metrics(p: np.ndarray) -> dict:
        out = {}
        for name, sel in (("all", slice(None)), ("moving", moving), ("static", static)):
            m = region_metrics(p[sel], gt[sel])
            out[name] = {"iou": m["iou"], "mse": m["mse"], "samples": int(p[sel].shape[0])}
        return out

    result = {"ckpt": str(ckpt), "history": t, "model": type(module).__name__}
    result["as_trained"] = metrics(predict(module, data, idx).numpy())
    if t > 1:
        fz = frozen(data, idx)
        result["history_frozen"] = metrics(predict(module, fz).numpy())
        w = frame_weights(module, data, idx[torch.from_numpy(moving)])
        result["frame_weights_moving"] = w.mean(axis=0).tolist()
    sel = idx[torch.from_numpy(moving)][:2048]
    result["input_share_moving"] = input_share(module, data, sel)
    return result


def main(argv: list[str] | None = None) -> int:
    args = parse_args(argv)
    *ckpts, data_dir = args.paths
    results = []
    for ckpt in ckpts:
        try:
            results.append(analyse(ckpt, data_dir, args.max_samples))
        except VopdataError as exc:
            print(f"{ckpt}: {exc}", file=sys.stderr)
            return 1
    head = ("run", "T", "IoU mov", "IoU mov frozen", "d IoU mov", "IoU static", "d IoU static",
            "frame weights (moving, oldest first)", "share range/tang/temporal")  # fmt: skip
    print("| " + " | ".join(head) + " |")
    print("|" + "|".join("---" for _ in head) + "|")
    for r in results:
        a = r["as_trained"]
        f = r.get("history_frozen")
        cells = [Path(r["ckpt"]).parent.name, str(r["history"]), f"{a['moving']['iou']:.4f}"]
        if f:
            cells += [f"{f['moving']['iou']:.4f}",
                      f"{a['moving']['iou'] - f['moving']['iou']:+.4f}",
                      f"{a['static']['iou']:.4f}",
                      f"{a['static']['iou'] - f['static']['iou']:+.4f}",
                      " ".join(f"{w:.3f}" for w in r["frame_weights_moving"])]  # fmt: skip
        else:
            cells += ["-", "-", f"{a['static']['iou']:.4f}", "-", "-"]
        cells.append("/".join(f"{s:.3f}" for s in r["input_share_moving"]))
        print("| " + " | ".join(cells) + " |")
    n = results[0]["as_trained"]
    print(f"\nsamples: {n['all']['samples']} ({n['moving']['samples']} moving, "
          f"{n['static']['samples']} static nearest obstacle)")  # fmt: skip
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
