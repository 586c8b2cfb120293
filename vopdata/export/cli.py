"""``vopdata export CKPT --out FILE [--format torchscript|export] [--half]``."""

from __future__ import annotations

import argparse

__all__ = ["REQUIRES", "register", "run"]

REQUIRES = ("torch",)  # vopdata.extras: `export` is offered only with it

_HELP = """Export a trained VOP-Net checkpoint for deployment.

Writes a TorchScript file (loads with torch.jit.load alone, no vopdata needed) whose
_extra_files["vopdata.json"] holds T, beams, range normalisation, d, v_max, the label config,
the schema version and the model config. --format export also writes a torch.export program
next to it (FILE with suffix .pt2). PyTorch marks TorchScript as deprecated; the exporter
silences those warnings, and the file still loads in Python and libtorch."""


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Adds the ``export`` subcommand."""
    parser = subparsers.add_parser(
        "export",
        help="export a checkpoint to TorchScript (and torch.export)",
        description=_HELP,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("checkpoint", metavar="CKPT", help="training checkpoint (.pt)")
    parser.add_argument("--out", required=True, metavar="FILE", help="TorchScript file to write")
    parser.add_argument(
        "--format",
        choices=("torchscript", "export"),
        default="torchscript",
        help="torchscript (default) or export: TorchScript plus a torch.export .pt2",
    )
    parser.add_argument(
        "--half", action="store_true", help="fp16 weights (inputs and outputs stay float32)"
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    """Exports and prints one line per written file."""
    from vopdata.export.core import export_checkpoint

    paths = export_checkpoint(args.checkpoint, args.out, format=args.format, half=args.half)
    for path in paths:
        print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KiB)")
    return 0
