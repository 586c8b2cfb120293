"""``vopdata viz PATH [--ckpt CKPT_OR_EXPORT] [--env K] [--episode E] [--steps A:B] --out FILE.rrd
[--spawn | --serve] [--png DIR] [--mp4 FILE]``."""

from __future__ import annotations

import argparse
import subprocess
import sys

__all__ = ["register", "run", "config_from_args"]

_HELP = """Write a rerun recording of one episode: the world (robot, obstacles, walls, LiDAR,
goal), the velocity space with the ground-truth safe region and the model's prediction (as in
the paper's Fig. 8), and IoU / FS / FU / MSE, speed and nearest-obstacle distance over time.
The file carries a blueprint, so `rerun FILE.rrd` opens on ground truth against prediction.

Without --ckpt it shows ground truth only; on data without labels (converted real bags) the
prediction alone; without obstacle states the obstacle layer is skipped. Predictions use the
same scan history the model sees in training (T frames, first frame repeated at an episode
start). --png and --mp4 draw stills and a video with OpenCV."""


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Adds the ``viz`` subcommand."""
    p = subparsers.add_parser(
        "viz",
        help="rerun recording (and PNG/MP4) of predictions vs ground truth",
        description=_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("path", metavar="PATH", help="shard (.mcap) or dataset folder")
    p.add_argument("--ckpt", metavar="CKPT_OR_EXPORT",
                   help="training checkpoint (.pt) or exported model (TorchScript, .pt2)")  # fmt: skip
    p.add_argument(
        "--env", type=int, metavar="K", help="env index within the shard (default: first)"
    )
    p.add_argument("--episode", type=int, metavar="E",
                   help="episode id within the shard (default: the env's first)")  # fmt: skip
    p.add_argument("--steps", metavar="A:B", help="keep steps A <= step < B (e.g. 0:500, 100:)")
    p.add_argument("--out", required=True, metavar="FILE.rrd", help="recording to write")
    view = p.add_mutually_exclusive_group()
    view.add_argument("--spawn", action="store_true", help="open a native rerun viewer on the file")
    view.add_argument("--serve", action="store_true",
                      help="serve the file to a web viewer (blocks until Ctrl-C)")  # fmt: skip
    p.add_argument("--png", metavar="DIR", help="write PNG stills of --png-steps here")
    p.add_argument("--png-steps", metavar="S,S,...",
                   help="steps to draw as stills (default: first, middle, last)")  # fmt: skip
    p.add_argument("--mp4", metavar="FILE", help="write an MP4 video of the selection")
    p.add_argument("--fps", type=float, help="video frame rate (default: real time, at most 60)")
    p.add_argument("--label-set", metavar="ID", help="label set to show (default: the model's)")
    p.add_argument("--vo", action="store_true", help="draw each obstacle's VO outline")
    p.add_argument("--skip-damaged", action="store_true",
                   help="use the readable part of shards that fail their checks, instead of "
                   "refusing them")  # fmt: skip
    p.set_defaults(func=run)
    return p


def config_from_args(args: argparse.Namespace):
    """The validated :class:`~vopdata.viz.VizConfig` of parsed arguments."""
    from vopdata.viz import VizConfig, parse_step_list, parse_steps

    return VizConfig(
        path=args.path,
        out=args.out,
        ckpt=args.ckpt,
        env=args.env,
        episode=args.episode,
        steps=parse_steps(args.steps),
        label_set=args.label_set,
        vo=args.vo,
        png_dir=args.png,
        png_steps=parse_step_list(args.png_steps),
        mp4=args.mp4,
        fps=args.fps,
        viewer="spawn" if args.spawn else "serve" if args.serve else "none",
        skip_damaged=args.skip_damaged,
    )


def run(args: argparse.Namespace) -> int:
    """Writes the outputs, prints what was written, then opens a viewer if asked."""
    from vopdata.viz import visualize

    config = config_from_args(args)
    res = visualize(config)
    ep = res.episode
    steps = f"steps {ep['steps'][0]}..{ep['steps'][1]}" if ep["steps"] else "no steps"
    print(
        f"wrote {res.recording} ({res.recording_bytes / 2**20:.1f} MiB, {ep['samples']} samples, "
        f"{ep['shard']} env {ep['env']} episode {ep['episode']} {steps}; "
        f"recorded in {res.record_seconds:.2f} s"
        + (f", predicted in {res.predict_seconds:.2f} s" if res.predict_seconds else "")
        + ")"
    )
    for path in res.pngs:
        print(f"wrote {path}")
    if res.mp4 is not None:
        print(f"wrote {res.mp4}")
    for note in res.notes:
        print(note if note.startswith("WARNING") else f"note: {note}")
    if config.viewer == "spawn":
        # The viewer reads the finished file (and its blueprint); it outlives this command.
        subprocess.Popen(
            [sys.executable, "-m", "rerun", str(res.recording)], start_new_session=True
        )
    elif config.viewer == "serve":
        return subprocess.call([sys.executable, "-m", "rerun", str(res.recording), "--web-viewer"])
    return 0
