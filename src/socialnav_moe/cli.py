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


def _seed_arg(p, default=None):
    p.add_argument("--seed", type=int, required=default is None, default=default,
                   help="random seed" + ("" if default is None else f" (default: {default})"))


def _max_steps_arg(p):
    p.add_argument("--max-steps", type=int, default=None,
                   help="stop after this many optimiser steps (tests, profiling)")


@command("tokenizer", "socialnav_moe.train.tokenizer_stage:main",
         "train the smoke/tiny byte-level BPE tokenizer on the training dialogues and captions")
def _tokenizer(p):
    _profile_args(p)
    p.add_argument("--data", required=True, help="dataset folder (its train.jsonl is read)")
    p.add_argument("--corpus", default=None, help="pretraining corpus folder (captions.jsonl)")
    p.add_argument("--out", required=True, help="tokenizer folder to write (save_pretrained)")


@command("align", "socialnav_moe.train.align:main",
         "Step I: image-text alignment by captioning (vision frozen, projector trained)")
def _align(p):
    _profile_args(p)
    p.add_argument("--slm", required=True, choices=["phi", "qwen", "stablelm"])
    p.add_argument("--vision", required=True, choices=["siglip", "clip"])
    p.add_argument("--tower", default=None, help="pretrain-vision output folder (smoke/tiny)")
    p.add_argument("--tokenizer", default=None, help="tokenizer folder (smoke/tiny)")
    p.add_argument("--corpus", required=True, help="pretraining corpus folder (images.npy, captions.jsonl)")
    p.add_argument("--out", required=True, help="model folder to write")
    _seed_arg(p, default=0)
    _max_steps_arg(p)


def _turns_arg(p):
    p.add_argument("--turns", default="multi", choices=["multi", "single"],
                   help="multi: one sample per dialogue; single: one per question/answer pair")


@command("sft", "socialnav_moe.train.sft:main",
         "Step II: supervised fine-tuning on the dialogues (assistant-only loss)")
def _sft(p):
    _profile_args(p)
    p.add_argument("--init", required=True, help="model folder to start from (align output)")
    p.add_argument("--data", required=True, help="dataset folder (train.jsonl, images/)")
    _turns_arg(p)
    p.add_argument("--vision-frozen", default="true", choices=["true", "false"],
                   help="true: freeze the vision tower (default); false: train it")
    _seed_arg(p)
    p.add_argument("--out", required=True, help="model folder to write")
    p.add_argument("--recipe", default=None, help="recipe slug (MLflow tag)")
    _max_steps_arg(p)


@command("rft", "socialnav_moe.train.rft:main",
         "reinforcement fine-tuning of the SFT model: DPO, or GRPO / GSPO with a hard, char or SSR reward")
def _rft(p):
    _profile_args(p)
    p.add_argument("--init", required=True, help="model folder to start from (SFT output)")
    p.add_argument("--data", required=True, help="dataset folder (train.jsonl, images/)")
    _turns_arg(p)
    p.add_argument("--method", required=True, choices=["dpo", "grpo", "gspo"])
    p.add_argument("--reward", default=None, choices=["hard", "char", "ssr", "none"],
                   help="GRPO/GSPO reward: hard (eq. 6), char (eq. 7), ssr (eq. 10); none for dpo")
    p.add_argument("--vision-frozen", default="true", choices=["true", "false"],
                   help="true: keep the vision tower frozen (default); false: train it too")
    _seed_arg(p)
    p.add_argument("--out", required=True, help="output folder: model/ and rft.json")
    p.add_argument("--recipe", default=None, help="recipe slug (MLflow tag)")
    _max_steps_arg(p)


@command("moeft", "socialnav_moe.train.moeft:main",
         "MoE fine-tuning: upcycle alternating FFNs into E experts, train experts + routers")
def _moeft(p):
    _profile_args(p)
    p.add_argument("--init", required=True, help="model folder to start from (RFT or SFT output)")
    p.add_argument("--data", required=True, help="dataset folder (train.jsonl, images/)")
    _turns_arg(p)
    p.add_argument("--experts", type=int, required=True, help="experts per MoE layer")
    p.add_argument("--top-k", type=int, required=True, help="experts per token")
    _seed_arg(p)
    p.add_argument("--out", required=True, help="model folder to write")
    p.add_argument("--recipe", default=None, help="recipe slug (MLflow tag)")
    _max_steps_arg(p)


@command("quick-eval", "socialnav_moe.evaluate.quick:main",
         "quick action accuracy of a model on a split (greedy action answers, parsed)")
def _quick_eval(p):
    p.add_argument("--model", required=True, help="model folder")
    p.add_argument("--data", required=True, help="dataset folder")
    p.add_argument("--split", default="test")
    _turns_arg(p)
    p.add_argument("--blank-images", action="store_true", help="feed a constant grey image")
    p.add_argument("--history", default="truth", choices=["truth", "generated"],
                   help="earlier answers: ground truth (default) or the model's own")
    p.add_argument("--out", default=None, help="write the result as JSON here")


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
