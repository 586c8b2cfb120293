"""``vopdata demo``: the main job end to end on a small embedded default.

collect (train + held-out) -> label -> train -> eval -> export -> viz, each through the same
subcommand a user would type, printing where every output went. It trains the recommended model
(:data:`vopdata.model_names.RECOMMENDED_FLAGS`: ``vopnet-static`` with ego-motion); ``vopdata train``
itself keeps the paper's ``vopnet`` as its default, for reproduction. It runs in well under 15
minutes on 2 cores.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path
from typing import Any

from vopdata.errors import VopdataError
from vopdata.io.outputs import check_output
from vopdata.model_names import RECOMMENDED_FLAGS

__all__ = ["DEMO", "register", "run"]

# The embedded default (datasets/demo.yaml: 32 envs x 150 steps per shard, curriculum levels
# spread uniformly): small enough for 2 cores, big enough to learn something.
DEMO: dict[str, Any] = {"scenario": "demo", "train_shards": 6, "test_shards": 2, "train_minutes": 4.0,
        "batch_size": 128}  # fmt: skip


def register(sub) -> None:
    p = sub.add_parser("demo", help="run collect -> label -> train -> eval -> export -> viz")
    p.add_argument("--out", default="demo-out", help="output folder (default: ./demo-out)")
    p.add_argument("--workers", type=int, default=2, help="collector worker processes")
    p.add_argument("--train-minutes", type=float, default=DEMO["train_minutes"],
                   help="training time budget in minutes")  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="seed of the collection and training")
    p.add_argument("--envs", type=int, default=None, help="envs per shard (recipe default 32)")
    p.add_argument("--steps", type=int, default=None, help="steps per shard (recipe default 150)")
    # The trainer's resume messages offer --restart; here it reaches the train stage.
    p.add_argument("--restart", action="store_true",
                   help="train from step 0 instead of resuming OUT/run (collection and labels "
                   "are kept: they resume or are reused)")  # fmt: skip
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from vopdata.cli import build_parser, main

    available = build_parser().get_default("available_commands")
    for needed in ("collect", "train", "eval", "export"):
        if needed not in available:
            raise VopdataError(f"demo: the `{needed}` stage is not installed; "
                               "pip install 'vopdata[all]'")  # fmt: skip
    out = check_output(args.out, flag="--out", kind="folder")
    data, test, runs = out / "data", out / "heldout", out / "run"
    outputs: list[tuple[str, Path]] = []

    def stage(name: str, argv: list[str]) -> None:
        t0 = time.perf_counter()
        print(f"\n== {name}: vopdata {' '.join(argv)}", flush=True)
        rc = main(argv)
        if rc != 0:
            raise VopdataError(f"demo: stage {name} failed (exit {rc}); see the lines above")
        print(f"== {name} done in {time.perf_counter() - t0:.1f} s", flush=True)

    common = ["--scenario", DEMO["scenario"], "--workers", str(args.workers), "--quiet"]
    for flag, value in (("--envs", args.envs), ("--steps", args.steps)):
        if value is not None:
            common += [flag, str(value)]
    stage("collect", ["collect", "sim", *common, "--shards", str(DEMO["train_shards"]),
                      "--seed", str(args.seed), "--out", str(data)])  # fmt: skip
    # Held out: another seed, never seen in training or model selection.
    stage("collect held-out", ["collect", "sim", *common, "--shards", str(DEMO["test_shards"]),
                               "--seed", str(args.seed + 1000), "--out", str(test)])  # fmt: skip
    outputs += [("training data", data), ("held-out data", test)]
    stage("info", ["info", str(data)])
    # The trainer holds out a seeded share of DATA's shards for validation and best.pt.
    stage("train", ["train", str(data), "--out", str(runs), *RECOMMENDED_FLAGS,
                    "--seed", str(args.seed), "--time-budget", str(args.train_minutes),
                    "--batch-size", str(DEMO["batch_size"]), "--quiet",
                    *(["--restart"] if args.restart else [])])  # fmt: skip
    ckpt = runs / "best.pt"
    outputs += [("checkpoints", runs), ("training log", runs / "log.jsonl")]
    stage("eval", ["eval", str(ckpt), str(test), "--baselines"])
    export = out / "vopnet.ts"
    stage("export", ["export", str(ckpt), "--out", str(export)])
    outputs.append(("TorchScript export", export))
    if "viz" in available:
        rrd, stills = out / "heldout.rrd", out / "stills"
        stage("viz", ["viz", str(test), "--ckpt", str(export), "--env", "0", "--out", str(rrd),
                      "--png", str(stills)])  # fmt: skip
        outputs += [("rerun recording", rrd), ("stills", stills)]
    print("\nOutputs:")
    for name, path in outputs:
        print(f"  {name:20s} {path}")
    return 0
