"""The CLI is a registry: every subcommand's handler resolves to a function, and its arguments
build (an entry whose ``module:function`` string is wrong would otherwise fail only when run)."""

import importlib

import pytest

from socialnav_moe import cli


@pytest.mark.parametrize("name", sorted(cli.COMMANDS))
def test_every_subcommand_resolves_to_a_handler(name):
    handler, help_text, add = cli.COMMANDS[name]
    module, _, function = handler.partition(":")
    assert callable(getattr(importlib.import_module(module), function)), handler
    assert help_text
    parser = cli.build_parser()
    with pytest.raises(SystemExit) as done:
        parser.parse_args([name, "--help"])
    assert done.value.code == 0


def test_the_parser_knows_every_registered_subcommand():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if a.__class__.__name__ == "_SubParsersAction")
    assert set(sub.choices) == set(cli.COMMANDS)
