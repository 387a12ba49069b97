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
TRACKED: set[str] = set()  # subcommands the dispatcher wraps in one MLflow run


def command(name: str, handler: str, help: str, track: bool = False):
    """Register a subcommand: ``handler`` is ``'module:function'``.

    ``track=True``: the handler logs nothing itself, so the dispatcher records the job as one
    MLflow run (rule = the subcommand, params = its arguments); the training, evaluation and
    report stages open their own runs with their metrics.
    """
    def deco(add: Adder) -> Adder:
        COMMANDS[name] = (handler, help, add)
        if track:
            TRACKED.add(name)
        return add
    return deco


def _profile_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--config", default="config.yaml", help="config file (default: config.yaml)")
    p.add_argument("--profile", default=None, help="profile (default: the config's `profile`)")


@command("synth", "socialnav_moe.data.synth:main",
         "generate the synthetic SNEI-like set (and, in smoke/tiny, the pretraining corpus)", track=True)
def _synth(p):
    _profile_args(p)
    p.add_argument("--out", required=True, help="dataset folder: train.jsonl, test.jsonl, images/")
    p.add_argument("--pretrain-out", default=None, help="pretraining corpus folder (smoke/tiny)")


@command("import-snei", "socialnav_moe.data.snei_import:import_main",
         "import real SNEI (LLaVA-format JSON or JSON Lines + image folder) and split it", track=True)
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
         "photometric weather and lighting augmentation of the training set", track=True)
def _augment(p):
    _profile_args(p)
    p.add_argument("--src", required=True, help="original dataset folder")
    p.add_argument("--out", required=True, help="augmented dataset folder to write")


@command("pretrain-vision", "socialnav_moe.train.vision.pretrain:main",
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


def _split_args(p):
    """The test records and how they are asked: data, split, turns, blank images."""
    p.add_argument("--data", required=True, help="dataset folder (<split>.jsonl, images/)")
    p.add_argument("--split", default="test")
    _turns_arg(p)
    p.add_argument("--blank-images", action="store_true", help="feed a constant grey image")


def _turns_arg(p):
    p.add_argument("--turns", default="multi", choices=["multi", "single"],
                   help="multi: the whole dialogue (training: one sample; inference: every question "
                        "in order, own answers as history); single: each question/answer pair alone")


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


@command("rft", "socialnav_moe.train.rft.stage:main",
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
    _split_args(p)
    p.add_argument("--history", default="truth", choices=["truth", "generated"],
                   help="earlier answers: ground truth (default) or the model's own")
    p.add_argument("--out", default=None, help="write the result as JSON here")


def _eval_config_args(p):
    p.add_argument("--config", default=None,
                   help="config file (default: ./config.yaml if present); given: log to MLflow")
    p.add_argument("--profile", default=None,
                   help="profile of the metric settings (default: the config's); given: log to MLflow")


def _predict_args(p):
    p.add_argument("--model", required=True, help="model folder")
    _split_args(p)
    p.add_argument("--no-cache", action="store_true",
                   help="re-encode the whole context every turn (no key/value cache reuse)")
    p.add_argument("--batch-size", type=int, default=60, help="dialogues generated together (default: 60)")
    p.add_argument("--max-new-tokens", type=int, default=64, help="cap of the action answer (default: 64)")
    p.add_argument("--history-max-new-tokens", type=int, default=128,
                   help="cap of every other answer (default: 128)")
    p.add_argument("--fps-frames", type=int, default=8,
                   help="action turns timed one at a time after a warm-up, for the per-frame FPS "
                        "of Table I (default: 8; 0: none)")


@command("predict", "socialnav_moe.evaluate.predict:main",
         "multi-turn greedy inference on a split: predictions.jsonl (action-turn timing, routing)")
def _predict(p):
    _predict_args(p)
    p.add_argument("--out", required=True, help="predictions.jsonl to write")
    p.add_argument("--config", default=None,
                   help="config whose action_question phrases to use (default: ./config.yaml if present)")


def _run_args(p):
    p.add_argument("--recipe", default=None, help="recipe slug (metrics.json, MLflow tag)")
    p.add_argument("--seed", type=int, default=None, help="seed of the run (metrics.json, MLflow tag)")


@command("score", "socialnav_moe.evaluate.score:main",
         "metrics of a predictions.jsonl: BERTScore, SBERT-cos, SMS, FPS, action and safety scores")
def _score(p):
    p.add_argument("--predictions", required=True, help="predictions.jsonl (predict or baseline)")
    p.add_argument("--out", required=True, help="metrics.json to write")
    _run_args(p)
    _eval_config_args(p)


@command("evaluate", "socialnav_moe.evaluate.score:evaluate_main",
         "predict then score in one process: OUT/predictions.jsonl and OUT/metrics.json")
def _evaluate(p):
    _predict_args(p)
    _run_args(p)
    p.add_argument("--out", required=True, help="folder for predictions.jsonl and metrics.json")
    _eval_config_args(p)


@command("baseline", "socialnav_moe.evaluate.baselines:main",
         "an OpenAI-compatible API model on the multi-turn protocol: predictions.jsonl")
def _baseline(p):
    p.add_argument("--name", required=True, help="a `baselines:` entry of the config")
    _split_args(p)
    p.add_argument("--limit", type=int, default=None, help="only the first N records")
    p.add_argument("--out", required=True, help="predictions.jsonl to write")
    p.add_argument("--config", default=None, help="config file (default: ./config.yaml if present)")
    p.add_argument("--base-url", default=None, help="override the entry's base_url")
    p.add_argument("--api-model", default=None, help="override the entry's model")
    p.add_argument("--api-key-env", default=None, help="override the entry's api_key_env")
    p.add_argument("--max-tokens", type=int, default=None, help="override the entry's max_tokens")


@command("report-data", "socialnav_moe.report.dataset:main",
         "dataset report: example-scenes figure, augmentation figure, statistics table", track=True)
def _report_data(p):
    _profile_args(p)
    p.add_argument("--original", required=True, help="original dataset folder")
    p.add_argument("--augmented", required=True, help="augmented dataset folder")
    p.add_argument("--out", required=True, help="report folder to write")


@command("report", "socialnav_moe.report.build:main",
         "the paper's tables (paper vs reproduced), its claims checked, figures and index.html")
def _report(p):
    _profile_args(p)
    p.add_argument("--out", required=True, help="report folder (reports/<profile>)")
    p.add_argument("--tables", nargs="+", default=None, metavar="TABLE",
                   help="build only these tables (e.g. table4_topk; `claims` for the claims table): "
                        "no figures or page; one MLflow run, rule report_table")
    p.add_argument("--baseline", action="append", default=None, metavar="LABEL=PATH",
                   help="metrics.json of an outside model (e.g. GPT-4o=results/tiny/baselines/gpt-4o/metrics.json;"
                        " {seed} and {profile} expand); repeatable")


def _tracked(args, handler):
    from socialnav_moe import config, tracking

    profile = args.profile or config.load(args.config)["profile"]
    params = {k: v for k, v in vars(args).items() if k != "command"}
    with tracking.run(args.command.replace("-", "_"), profile, params=params):
        return handler(args)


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
        handler = getattr(importlib.import_module(module), func)
        if args.command in TRACKED:
            result = _tracked(args, handler)
        else:
            result = handler(args)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return int(result or 0)
