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


@pytest.mark.parametrize("method, reward, problem", [
    ("dpo", "ssr", "RFT method dpo takes no reward, got 'ssr'"),
    ("gspo", "none", "RFT method gspo needs a reward"),
])
def test_rft_checks_its_method_and_reward_once_with_one_line(tmp_path, capsys, method, reward, problem):
    """The stage's method and reward are checked by ``config.parse_rft`` (the recipes' own check),
    before any model is read."""
    from pathlib import Path

    config = str(Path(__file__).resolve().parents[1] / "config.yaml")
    rc = cli.main(["rft", "--config", config, "--profile", "smoke", "--init", str(tmp_path / "none"),
                   "--data", str(tmp_path), "--seed", "0", "--out", str(tmp_path / "out"),
                   "--method", method, "--reward", reward])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and problem in err[0], err
    assert not (tmp_path / "out").exists()
