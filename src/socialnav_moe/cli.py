"""``python -m socialnav_moe <stage> ...``: one subcommand per pipeline stage.

Each Snakemake rule calls exactly one of these. Arguments are declared here; the handler
(``module:function`` taking the parsed namespace) is imported only when its subcommand runs,
so that ``--help`` and light stages never pay for torch, transformers or trl.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Callable

from socialnav_moe.errors import InputError

Adder = Callable[[argparse.ArgumentParser], None]
COMMANDS: dict[str, tuple[str, str, Adder]] = {}


def command(name: str, handler: str, help: str):
    """Register a subcommand: ``handler`` is ``'module:function'``."""
    def deco(add: Adder) -> Adder:
        COMMANDS[name] = (handler, help, add)
        return add
    return deco


def _profile_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="config.yaml", help="config file (default: config.yaml)")
    p.add_argument("--profile", default=None, help="profile (default: the config's `profile`)")


@command("synth", "socialnav_moe.data.synth:main",
         "generate the synthetic SNEI-like set (and, in smoke/tiny, the pretraining corpus)")
def _synth(p):
    _profile_args(p)
    p.add_argument("--out", required=True, help="dataset folder: train.jsonl, test.jsonl, images/")
    p.add_argument("--pretrain-out", default=None, help="pretraining corpus folder (smoke/tiny)")


@command("import-snei", "socialnav_moe.data.snei:import_main",
         "import real SNEI (LLaVA-format JSON or JSON Lines + image folder) and split it")
def _import(p):
    _profile_args(p)
    p.add_argument("--out", required=True, help="dataset folder to write")
    p.add_argument("--annotations", default=None, help="override the config's annotation file")
    p.add_argument("--images", default=None, help="override the config's image folder")


@command("validate-data", "socialnav_moe.data.snei:validate_main",
         "check a conversation file: prints `ok: N records` or one `error:` line (exit 2)")
def _validate(p):
    p.add_argument("file", help="JSON array or JSON Lines, project or raw LLaVA format")
    p.add_argument("--images", required=True, help="the folder image paths are relative to")
    p.add_argument("--config", default=None, help="config whose action_question phrases to use")


@command("augment", "socialnav_moe.data.augment:main",
         "photometric weather and lighting augmentation of the training set")
def _augment(p):
    _profile_args(p)
    p.add_argument("--src", required=True, help="original dataset folder")
    p.add_argument("--out", required=True, help="augmented dataset folder to write")


@command("pretrain-vision", "socialnav_moe.train.pretrain_vision:main",
         "pretrain a tiny vision tower on the pretraining corpus (SigLIP sigmoid / CLIP InfoNCE)")
def _pretrain_vision(p):
    _profile_args(p)
    p.add_argument("--vision", required=True, choices=["siglip", "clip"])
    p.add_argument("--corpus", required=True, help="pretraining corpus folder (images.npy, captions.jsonl)")
    p.add_argument("--data", required=True, help="SNEI-like dataset folder, for the linear probe")
    p.add_argument("--out", required=True, help="output folder: tower/ (safetensors), probe.json")


@command("report-data", "socialnav_moe.report.dataset:main",
         "dataset report: example-scenes figure, augmentation figure, statistics table")
def _report_data(p):
    _profile_args(p)
    p.add_argument("--original", required=True, help="original dataset folder")
    p.add_argument("--augmented", required=True, help="augmented dataset folder")
    p.add_argument("--out", required=True, help="report folder to write")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="socialnav_moe", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="<stage>")
    for name, (_, help_, add) in COMMANDS.items():
        add(sub.add_parser(name, help=help_, description=help_))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    module, func = COMMANDS[args.command][0].split(":")
    try:
        result = getattr(importlib.import_module(module), func)(args)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return int(result or 0)
