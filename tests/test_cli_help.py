"""The command line's help a new user reads: every verb has a description, every flag a help
text, and every flag with a default shows it."""

from __future__ import annotations

import argparse

from vopdata.cli import build_parser


def _parsers(parser: argparse.ArgumentParser, path: str = "vopdata"):
    yield path, parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, child in action.choices.items():
                yield from _parsers(child, f"{path} {name}")


def test_every_verb_and_flag_is_described_with_its_default():
    missing, no_default = [], []
    seen = 0
    for path, parser in _parsers(build_parser()):
        seen += 1
        if not (parser.description or "").strip():
            missing.append(f"{path}: no description")
        text = parser.format_help()
        for action in parser._actions:
            if isinstance(action, (argparse._HelpAction, argparse._VersionAction,
                                   argparse._SubParsersAction)):  # fmt: skip
                continue
            name = action.option_strings[0] if action.option_strings else action.dest
            if not (action.help or "").strip():
                missing.append(f"{path} {name}: no help text")
            elif action.option_strings and action.default not in (None, False, argparse.SUPPRESS):
                # The formatted help of this flag must name its default.
                helptext = parser._get_formatter()._expand_help(action)
                if "default" not in helptext.lower():
                    no_default.append(f"{path} {name}")
        assert "%(default)" not in text
    assert seen >= 12  # the top level, the verbs and the collectors
    assert not missing, "\n".join(missing)
    assert not no_default, "\n".join(no_default)


def test_top_level_help_says_what_the_tool_does():
    text = build_parser().format_help()
    assert "``" not in text and "safe velocity region" in text


def test_the_command_table_names_the_verbs_each_module_registers():
    # `vopdata VERB` imports VERB's module alone through this table: a verb missing from it
    # would still work (every module registers when none matches) but pay for all of them.
    import importlib

    from vopdata.cli import _COMMAND_MODULES

    for module, verbs in _COMMAND_MODULES.items():
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(module).register(sub)
        assert tuple(sub.choices) == verbs, module
    every = [v for verbs in _COMMAND_MODULES.values() for v in verbs]
    assert len(every) == len(set(every))
    assert set(build_parser().get_default("available_commands")) <= set(every)
    # One verb's parser holds that module's verbs only, and still runs the same function.
    only = build_parser("info")
    assert only.get_default("available_commands") is None
    assert only.parse_args(["info", "x"]).func is build_parser().parse_args(["info", "x"]).func
