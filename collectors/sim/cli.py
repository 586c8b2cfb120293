"""``vopdata collect sim ...``: the MuJoCo sim collector's verb."""

from __future__ import annotations

__all__ = ["REQUIRES", "register", "run_sim"]

REQUIRES = ("mujoco",)  # vopdata.extras: `collect sim` is offered only with it


def register(sub) -> None:
    """Add ``sim`` to ``vopdata collect``."""
    s = sub.add_parser(
        "sim",
        help="collect shards in the MuJoCo sim arena",
        description="Collect E envs x H steps per shard in a MuJoCo scenario, in parallel, "
        "deterministically and resumably; then label the dataset (unless --no-label).",
    )
    s.add_argument(
        "--scenario", default="training", help="recipe name (datasets/NAME.yaml) or path"
    )
    s.add_argument("--out", required=True, help="dataset folder to write (resumes if it exists)")
    s.add_argument("--shards", type=int, default=None, help="number of shards K (recipe default)")
    s.add_argument("--envs", type=int, default=None, help="parallel envs E per shard")
    s.add_argument("--steps", type=int, default=None, help="recorded steps H per shard")
    s.add_argument(
        "--seed",
        type=int,
        default=0,
        help="seed of the whole collection (same seed and config: same bytes)",
    )
    s.add_argument("--workers", type=int, default=1, help="local worker processes")
    s.add_argument("--lidar-noise", type=float, default=None, metavar="SIGMA",
                   help="LiDAR range noise sigma in m; 0 turns all LiDAR noise off")  # fmt: skip
    s.add_argument("--depth", action="store_true",
                   help="also record depth images (the recipe's depth camera, 22 x 40 by default)")  # fmt: skip
    s.add_argument("--ray", nargs="?", const="auto", default=None, metavar="ADDRESS",
                   help="run shards as Ray tasks on a cluster (default address: auto)")  # fmt: skip
    s.add_argument("--no-label", action="store_true", help="skip labelling after collection")
    s.add_argument("--driver", default=None,
                   help="basic, vo (the safe velocity nearest the goal's in --predictor's region; "
                   "docs/closed_loop.md), a TorchScript .pt policy, or module:function "
                   "(recipe default)")  # fmt: skip
    s.add_argument("--chain-shards", type=int, default=None,
                   help="consecutive shards that continue one rollout (recipe default)")  # fmt: skip
    s.add_argument("--warmup-steps", type=int, default=None,
                   help="unrecorded steps at the start of each rollout (recipe default)")  # fmt: skip
    s.add_argument("--initial-level", default=None, metavar="LEVEL",
                   help="curriculum level envs start at, or 'uniform' (recipe default)")  # fmt: skip
    s.add_argument("--predictor", default=None, metavar="FILE",
                   help="the region --driver vo steers by (a checkpoint, an export, gt, "
                   "baseline:static or baseline:cluster), or the VOP-Net export that a "
                   "--driver POLICY.pt reads (its input: the wrapped observation)")  # fmt: skip
    s.add_argument("--replay-data", default=None, metavar="PATH",
                   help="track file of a replay scenario (ETH/UCY `frame ped_id x y`)")  # fmt: skip
    s.add_argument("--quiet", action="store_true", help="no progress bars")
    s.set_defaults(func=run_sim)


def run_sim(args) -> int:
    from vopdata.collectors.sim.collect import CollectConfig, collect

    cfg = CollectConfig(
        scenario=args.scenario,
        out=args.out,
        shards=args.shards,
        envs=args.envs,
        steps=args.steps,
        seed=args.seed,
        workers=args.workers,
        lidar_noise=args.lidar_noise,
        depth=True if args.depth else None,
        ray_address=args.ray,
        label=not args.no_label,
        driver=args.driver,
        chain_shards=args.chain_shards,
        warmup_steps=args.warmup_steps,
        initial_level=args.initial_level,
        replay_data=args.replay_data,
        predictor=args.predictor,
        progress=not args.quiet,
    )
    res = collect(cfg)
    rate = res.env_steps / max(res.seconds, 1e-9)
    print(
        f"collected {res.out}: {len(res.written)} shards written, {len(res.kept)} kept, "
        f"{res.env_steps} env-steps in {res.seconds:.1f} s ({rate:.0f} env-steps/s)"
    )
    assert res.stats is not None  # collect() always sets it
    print(res.stats.table())
    if res.label_report is not None:
        r = res.label_report
        print(f"labels {r.config_id}: {r.count('labelled')} shards labelled, "
              f"{r.count('skipped')} already labelled")  # fmt: skip
    return 0
