"""The ``vopdata`` command line.

Each stage module registers its own subcommand through a ``register(subparsers)`` function that
adds a parser and sets ``func`` (``args -> int`` exit code). Any :class:`VopdataError` becomes one
line on stderr and exit code 2, never a traceback.

Start-up: registering a verb imports no heavy dependency (torch, mujoco, rerun, ray, the MCAP
stack); each verb imports what it needs when it runs, and the package faces
(``vopdata.io``, ``vopdata.labels``, ...) import their modules on first use
(:mod:`vopdata.lazy`). A verb whose optional extra is missing is not offered
(:mod:`vopdata.extras`, the one rule). ``bench/bench_cli_start.py`` measures the start-up;
``tests/test_cli_imports.py`` checks which verbs stay torch-free.
"""

from __future__ import annotations

import argparse
import os
import sys

from vopdata import __version__
from vopdata.errors import VopdataError
from vopdata.extras import missing_extra_message, register_verbs

__all__ = ["build_parser", "main"]

# Modules whose ``register(subparsers)`` adds subcommands -> those subcommands, in --help order.
# The rule: a verb lives in ``<stage>/cli.py`` of the stage that owns it; ``demo``, the one
# cross-stage verb, in ``vopdata/demo.py``. This table is all this module knows of them; the
# verb names let ``vopdata VERB ...`` import that verb's module alone (tests/test_cli_help.py
# checks them against what each module registers).
_COMMAND_MODULES = {
    "vopdata.io.cli": ("info", "validate"),
    "vopdata.labels.cli": ("label",),
    "vopdata.collectors.cli": ("collect",),  # its own registry of collectors
    "vopdata.train.cli": ("train",),
    "vopdata.evaluate.cli": ("eval",),
    "vopdata.export.cli": ("export",),
    "vopdata.viz.cli": ("viz",),
    "vopdata.demo": ("demo",),
}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The ``vopdata`` parser: every verb, or only the module of ``command`` when it names one.

    Args:
        command: a verb about to run. Its module alone registers, so that one verb never pays
            for another's imports; without it (``--help``, the tests) every verb registers and
            the ``available_commands`` default lists those installed.
    """
    parser = argparse.ArgumentParser(
        prog="vopdata",
        description="vopdata: collect LiDAR navigation data in simulation, label every sample "
        "with its exact safe velocity region, train, evaluate, export and view VOP-Net. "
        "`vopdata COMMAND --help` describes each command.",
    )
    parser.add_argument("--version", action="version", version=f"vopdata {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    wanted = [m for m, verbs in _COMMAND_MODULES.items() if command in verbs]
    # A stage whose optional extra is not installed simply has no subcommand.
    register_verbs(sub, wanted or _COMMAND_MODULES)
    if wanted and command not in sub.choices:  # not installed: the full list says what is
        return build_parser()
    if not wanted:
        parser.set_defaults(available_commands=frozenset(sub.choices))
    _finish_help(parser)
    return parser


class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Keeps the verbs' own line breaks and shows each flag's default where it has one."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        shown = "%(default)" in text or "default" in text.lower()
        if shown or default in (None, False, argparse.SUPPRESS) or action.option_strings == []:
            return text
        return f"{text} (default: %(default)s)"


def _finish_help(parser: argparse.ArgumentParser) -> None:
    """Every parser shows defaults the same way, and every verb has a description."""
    parser.formatter_class = _HelpFormatter
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, child in action.choices.items():
                if not child.description:
                    child.description = helps.get(name)
                _finish_help(child)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    parser = build_parser(argv[0] if argv else None)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        rc = int(args.func(args) or 0)
        sys.stdout.flush()  # a reader that left early (``| head``) surfaces here
        return rc
    except VopdataError as exc:
        print(f"vopdata {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as exc:  # an optional extra that this run of the verb needs
        message = missing_extra_message(exc)
        if message is None:
            raise
        print(f"vopdata {args.command}: error: {message}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # an OSError, but no error of the user's
        return _closed_pipe()
    except OSError as exc:  # a file the user named cannot be read or written
        from vopdata.io.outputs import explain_os_error

        print(f"vopdata {args.command}: error: {explain_os_error(exc)}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"vopdata {args.command}: interrupted", file=sys.stderr)
        return 130


def _closed_pipe() -> int:
    """The reader of stdout went away (``| head``): stop quietly, as Unix tools do."""
    # Point stdout at /dev/null so that the interpreter's final flush cannot fail again.
    devnull = os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, sys.stdout.fileno())
    os.close(devnull)
    return 141  # 128 + SIGPIPE, what a shell reports for a tool killed by the closed pipe


if __name__ == "__main__":
    sys.exit(main())
