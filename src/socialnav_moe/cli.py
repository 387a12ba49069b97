"""``python -m socialnav_moe <stage> ...``: one subcommand per pipeline stage; each Snakemake rule
calls one. The handler (``module:function``) is imported only when its subcommand runs, so that
``--help`` and light stages never pay for torch; it is called as ``handler(args, ctx)`` with the
:class:`~socialnav_moe.context.Context` resolved here once."""

from __future__ import annotations

import argparse
import importlib
import sys
from typing import Callable

from socialnav_moe import arguments as A
from socialnav_moe.checks import args as check_args
from socialnav_moe.errors import InputError

Adder = Callable[[argparse.ArgumentParser], None]
COMMANDS: dict[str, tuple[str, str, Adder]] = {}
TRACKED: set[str] = set()  # subcommands the dispatcher wraps in one MLflow run
# What each stage's handler reads of the config: dotted paths (the workflow fills in the job's
# wildcards and ``{table_rows}``); a rule passes them as its params (common.smk: stage_params).
READS: dict[str, tuple[str, ...]] = {}
_P, _AQ = "profiles.{profile}", "action_question"  # the job's profile; the action-question phrases
CONFIG: dict[str, str] = {}  # subcommand -> "required" | "optional" (absent: takes no config)


def command(name: str, handler: str, help: str, track: bool = False, config: str | None = "required",
            reads: tuple[str, ...] = (), shippable: bool = False):
    """Register a subcommand: ``handler`` is ``'module:function'``, called ``handler(args, ctx)``.

    ``config``: ``"required"`` (``--config``, default ./config.yaml, must exist), ``"optional"``
    (./config.yaml if present, else the defaults of :mod:`socialnav_moe.settings`) or None (no
    config; ``ctx`` is None). ``track=True``: the handler logs nothing itself, so the dispatcher
    records the job as one MLflow run (rule = the subcommand, params = its arguments); the
    training, evaluation and report stages open their own runs with their metrics. ``reads``:
    the config the handler reads (:data:`READS`). ``shippable``: ``--shipped ARTIFACT`` copies the
    output from the shipped foundation (:mod:`socialnav_moe.shipped`) instead of running.
    """
    def deco(add: Adder) -> Adder:
        def add_all(p: argparse.ArgumentParser) -> None:
            if config is not None:
                A.profile(p, config == "required")
            if shippable:
                p.add_argument("--shipped", default=None, metavar="ARTIFACT", help="copy the output from here")
            add(p)
        COMMANDS[name] = (handler, help, add_all)
        READS[name] = tuple(reads)
        if config is not None:
            CONFIG[name] = config
        if track:
            TRACKED.add(name)
        return add
    return deco


@command("synth", "socialnav_moe.data.synth:main",
         "generate the synthetic SNEI-like set (and, in smoke/tiny, the pretraining corpus)", track=True,
         reads=(f"{_P}.data",))
def _synth(p):
    A.out(p, "dataset folder: train.jsonl, test.jsonl, images/")
    p.add_argument("--pretrain-out", default=None, help="pretraining corpus folder (smoke/tiny)")


@command("import-snei", "socialnav_moe.data.snei_import:import_main",
         "import real SNEI (LLaVA-format JSON or JSON Lines + image folder) and split it", track=True,
         reads=(f"{_P}.data", _AQ))
def _import(p):
    A.out(p, "dataset folder to write")
    p.add_argument("--annotations", default=None, help="override the config's annotation file")
    p.add_argument("--images", default=None, help="override the config's image folder")


@command("validate-data", "socialnav_moe.data.snei:validate_main",
         "check a conversation file: prints `ok: N records` or one `error:` line (exit 2)", config="optional")
def _validate(p):
    p.add_argument("file", help="JSON array or JSON Lines, project or raw LLaVA format")
    p.add_argument("--images", required=True, help="the folder image paths are relative to")


@command("augment", "socialnav_moe.data.augment:main",
         "photometric weather and lighting augmentation of the training set", track=True,
         reads=(f"{_P}.augment",))
def _augment(p):
    p.add_argument("--src", required=True, help="original dataset folder")
    A.out(p, "augmented dataset folder to write")


@command("pretrain-vision", "socialnav_moe.train.vision.pretrain:main",
         "pretrain a tiny vision tower on the pretraining corpus (SigLIP sigmoid / CLIP InfoNCE)",
         reads=(f"{_P}.pretrain_vision", f"{_P}.model.vision", _AQ), shippable=True)
def _pretrain_vision(p):
    p.add_argument("--vision", required=True, choices=["siglip", "clip"])
    p.add_argument("--corpus", required=True, help="pretraining corpus folder (images.npy, captions.jsonl)")
    p.add_argument("--data", required=True, help="SNEI-like dataset folder, for the linear probe")
    A.out(p, "output folder: tower/ (safetensors), probe.json")


@command("tokenizer", "socialnav_moe.train.tokenizer_stage:main",
         "train the smoke/tiny byte-level BPE tokenizer on the training dialogues and captions",
         reads=(f"{_P}.model.text.vocab_size",), shippable=True)
def _tokenizer(p):
    p.add_argument("--data", required=True, help="dataset folder (its train.jsonl is read)")
    p.add_argument("--corpus", default=None, help="pretraining corpus folder (captions.jsonl)")
    A.out(p, "tokenizer folder to write (save_pretrained)")


@command("pretrain-lm", "socialnav_moe.train.lm_pretrain:main",
         "smoke/tiny: pretrain one language model architecture on the corpus dialogues (text only)",
         reads=(f"{_P}.train.pretrain_lm", f"{_P}.model.text"), shippable=True)
def _pretrain_lm(p):
    p.add_argument("--slm", required=True, choices=["phi", "qwen", "stablelm"])
    p.add_argument("--tokenizer", required=True, help="tokenizer folder")
    p.add_argument("--corpus", required=True, help="pretraining corpus folder (captions.jsonl)")
    A.out(p, "folder to write (the causal LM, save_pretrained)")
    A.seed(p, default=0)
    A.max_steps(p)


@command("probe-lm", "socialnav_moe.evaluate.lm_probe:main",
         "smoke/tiny: a pretrained language model's action answers from the annotated earlier answers (text only)",
         reads=(_AQ,))
def _probe_lm(p):
    p.add_argument("--lm", required=True, help="pretrain-lm output folder")
    p.add_argument("--tokenizer", required=True, help="tokenizer folder")
    p.add_argument("--data", required=True, help="dataset folder (<split>.jsonl, images/)")
    p.add_argument("--split", default="test")
    A.out(p, "JSON file to write")


@command("align", "socialnav_moe.train.align:main",
         "Step I: image-text alignment by captioning (vision frozen, projector trained)",
         reads=(f"{_P}.train.align", f"{_P}.model"), shippable=True)
def _align(p):
    p.add_argument("--slm", required=True, choices=["phi", "qwen", "stablelm"])
    p.add_argument("--vision", required=True, choices=["siglip", "clip"])
    p.add_argument("--tower", default=None, help="pretrain-vision output folder (smoke/tiny)")
    p.add_argument("--tokenizer", default=None, help="tokenizer folder (smoke/tiny)")
    p.add_argument("--lm", default=None, help="pretrain-lm output folder (smoke/tiny; else a fresh LM)")
    p.add_argument("--corpus", required=True, help="pretraining corpus folder (images.npy, captions.jsonl)")
    A.out(p)
    A.seed(p, default=0)
    A.max_steps(p)


@command("sft", "socialnav_moe.train.sft:main",
         "Step II: supervised fine-tuning on the dialogues (assistant-only loss)",
         reads=(f"{_P}.train.sft", _AQ))
def _sft(p):
    A.training(p, "align output")
    A.vision_frozen(p)


@command("rft", "socialnav_moe.train.rft.stage:main",
         "reinforcement fine-tuning of the SFT model: DPO, or GRPO / GSPO with a hard, char or SSR reward",
         reads=(f"{_P}.train.rft", f"{_P}.metrics", _AQ))
def _rft(p):
    A.training(p, "SFT output", "output folder: model/ and rft.json")
    from socialnav_moe.config import REWARDS, RFT_METHODS

    p.add_argument("--method", required=True, choices=[m for m in RFT_METHODS if m != "none"])
    p.add_argument("--reward", default=None, choices=[*REWARDS, "none"],
                   help="GRPO/GSPO reward: hard (eq. 6), char (eq. 7), ssr (eq. 10); none for dpo")
    A.vision_frozen(p)


@command("moeft", "socialnav_moe.train.moeft:main",
         "MoE fine-tuning: upcycle alternating FFNs into E experts, train experts + routers",
         reads=(f"{_P}.train.moeft", _AQ))
def _moeft(p):
    A.training(p, "RFT or SFT output")
    p.add_argument("--experts", type=int, required=True, help="experts per MoE layer")
    p.add_argument("--top-k", type=int, required=True, help="experts per token")


@command("sizes", "socialnav_moe.analysis.sizes:main",
         "total / active parameters of every architecture of the recipes and the estimated memory "
         "of each training stage, from the checkpoints' published configs (meta device, no weights)")
def _sizes(p):
    p.add_argument("--out", default=None, help="also write the figures as JSON")


command("check-visibility", "socialnav_moe.checks.visibility:main",
        "data check: a small probe reads each fact the planner reads from the pixels (or from a trained "
        "tower's features) of held-out scenes", track=True, reads=(f"{_P}.checks", f"{_P}.data"),
        shippable=True)(check_args.visibility)
command("check-stated-facts", "socialnav_moe.checks.stated_facts:main",
        "data check: does the annotated action follow from the facts the earlier answers state?",
        track=True, reads=(f"{_P}.checks", f"{_P}.data"), shippable=True)(check_args.stated_facts)
command("check-description", "socialnav_moe.checks.description:main",
        "diagnosis: which facts a model's own description states as the annotation does",
        config=None)(check_args.predictions)
command("check-own-decision", "socialnav_moe.checks.own_decision:main",
        "diagnosis: is a wrong action the one the model's own description implies, or a decision error?",
        config=None)(check_args.predictions)


@command("act", "socialnav_moe.evaluate.navigator:main",
         "one frame -> one action: the answer, its direction and speed, and the latency", config=None)
def _act(p):
    p.add_argument("--model", required=True, help="a model folder of any stage")
    p.add_argument("--image", required=True, help="the camera frame")
    p.add_argument("--question", default=None, help="the action question (default: the SNEI one)")
    p.add_argument("--history", default=None,
                   help="JSON array of earlier {question, answer} turns (default: the model answers "
                        "the perception, prediction and reasoning questions itself)")
    p.add_argument("--json", action="store_true", help="print the decision as JSON")


@command("serve", "socialnav_moe.evaluate.serve:main",
         "a trained model behind HTTP: POST /act {image: base64, history?, question?} -> the decision",
         config=None)
def _serve(p):
    p.add_argument("--model", required=True, help="a model folder of any stage")
    p.add_argument("--host", default="127.0.0.1", help="the address to bind (default: this machine only)")
    p.add_argument("--port", type=int, default=8000)


@command("predict", "socialnav_moe.evaluate.predict:main",
         "multi-turn greedy inference on a split: predictions.jsonl (action-turn timing, routing)",
         config="optional")
def _predict(p):
    A.predict(p)
    A.out(p, "predictions.jsonl to write")


@command("score", "socialnav_moe.evaluate.score:main",
         "metrics of a predictions.jsonl: BERTScore, SBERT-cos, SMS, FPS, action and safety scores "
         "(logged to MLflow when --config or --profile is given)", config="optional")
def _score(p):
    p.add_argument("--predictions", required=True, help="predictions.jsonl (predict or baseline)")
    A.out(p, "metrics.json to write")
    A.run(p)


@command("evaluate", "socialnav_moe.evaluate.score:evaluate_main",
         "predict then score in one process: OUT/predictions.jsonl and OUT/metrics.json "
         "(logged to MLflow when --config or --profile is given)", config="optional",
         reads=(f"{_P}.eval", f"{_P}.metrics", _AQ))
def _evaluate(p):
    A.predict(p)
    A.run(p)
    A.out(p, "folder for predictions.jsonl and metrics.json")


@command("bertscore-baseline", "socialnav_moe.evaluate.rescaling:main",
         "the profile's BERTScore rescaling baseline, for every evaluation", config="optional", track=True,
         reads=tuple(f"{_P}.{k}" for k in ("eval.bertscore_model", "eval.bertscore_layers", "eval.baseline_pairs",
                                         "eval.rescale_with_baseline", "metrics.ssr_model", "metrics.ssr_layers")))
def _bertscore_baseline(p):
    A.out(p, "bertscore_baseline.json to write")


@command("baseline", "socialnav_moe.evaluate.baselines:main",
         "an OpenAI-compatible API model on the multi-turn protocol: predictions.jsonl", config="optional")
def _baseline(p):
    p.add_argument("--name", required=True, help="a `baselines:` entry of the config")
    A.split(p)
    p.add_argument("--limit", type=int, default=None, help="only the first N records")
    A.out(p, "predictions.jsonl to write")
    p.add_argument("--base-url", default=None, help="override the entry's base_url")
    p.add_argument("--api-model", default=None, help="override the entry's model")
    p.add_argument("--api-key-env", default=None, help="override the entry's api_key_env")
    p.add_argument("--max-tokens", type=int, default=None, help="override the entry's max_tokens")


@command("report-data", "socialnav_moe.report.dataset:main",
         "dataset report: example-scenes figure, augmentation figure, statistics table", track=True,
         reads=(f"{_P}.augment.seed",))
def _report_data(p):
    p.add_argument("--original", required=True, help="original dataset folder")
    p.add_argument("--augmented", required=True, help="augmented dataset folder")
    p.add_argument("--checks", nargs="*", default=None, metavar="JSON",
                   help="the JSON files of check-visibility and check-stated-facts: the data checks to show")
    A.out(p, "report folder to write")


@command("report", "socialnav_moe.report.assemble:main",
         "the paper's tables (paper vs reproduced), its claims checked, figures and index.html",
         reads=(f"{_P}.seeds", f"{_P}.table_seeds", "final", "{table_rows}"))
def _report(p):
    A.out(p, "report folder (reports/<profile>)")
    p.add_argument("--tables", nargs="+", default=None, metavar="TABLE",
                   help="build only these tables (e.g. table4_topk; `claims` for the claims table): "
                        "no figures or page; one MLflow run, rule report_table")
    p.add_argument("--baseline", action="append", default=None, metavar="LABEL=PATH",
                   help="metrics.json of an outside model (e.g. GPT-4o=results/tiny/baselines/gpt-4o/metrics.json;"
                        " {seed} and {profile} expand); repeatable")


@command("sweep", "socialnav_moe.analysis.sweep:main",
         "one setting's candidate values, each trained by a stage and scored on the validation split")
def _sweep(p):
    p.add_argument("--set", required=True, metavar="KEY=V1,V2,...",
                   help="the dotted config key and its values, e.g. profiles.tiny.train.moeft.epochs=2,3,4")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds of each value (default: 0)")
    p.add_argument("--eval-data", required=True, help="dataset folder with val.jsonl (e.g. results/tiny/data/original)")
    p.add_argument("--score", default="evaluate", choices=["evaluate", "probe-lm"],
                   help="how a model is scored on val.jsonl (probe-lm: a pretrain-lm language model)")
    p.add_argument("--tokenizer", default=None, help="tokenizer folder (--score probe-lm)")
    A.out(p, "sweep folder: <value>/seed<S>/{run,val}, sweep.json")
    p.add_argument("stage", nargs=argparse.REMAINDER,
                   help="-- STAGE ARGS [:: STAGE ARGS ...]: the stage (chain) to run (no --config, --seed, --out)")


@command("ship-foundation", "socialnav_moe.shipped:pack_main",
         "copy a profile's built foundation into foundation/<profile>/ with its manifest")
def _ship(p):
    p.add_argument("--results", required=True, help="results/<profile>")
    p.add_argument("--artifacts", required=True, help='JSON: {name: {"rule", "settings"}} (the workflow\'s)')
    A.out(p, "foundation/<profile>")


@command("report-summary", "socialnav_moe.report.summary:main",
         "the results at a glance, OUT/summary.md, from OUT/tables and the DAG's record")
def _report_summary(p):
    A.out(p, "report folder (reports/<profile>) whose tables/ it reads")
    p.add_argument("--dag", default=None, metavar="JSON",
                   help="benchmarks/results/dag_<profile>.json (benchmarks/dag_bench.py): the time section")
    p.add_argument("--foundation", default=None, metavar="JSON",
                   help="benchmarks/results/foundation_<profile>.json (dag_bench.py --foundation): "
                        "the foundation built from scratch")


def _tracked(args, ctx, handler):
    from socialnav_moe import tracking

    params = {k: v for k, v in vars(args).items() if k != "command"}
    with tracking.run(args.command.replace("-", "_"), ctx.profile, params=params):
        return handler(args, ctx)


def context(args):
    """The subcommand's :class:`~socialnav_moe.context.Context` (None: it takes no config)."""
    from socialnav_moe.context import load_context

    kind = CONFIG.get(args.command)
    if kind is None:
        return None
    return load_context(args.config, args.profile, required=kind == "required",
                        explicit=args.config is not None or args.profile is not None)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="socialnav_moe", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, metavar="<stage>")
    for name, (_, help_, add) in COMMANDS.items():
        add(sub.add_parser(name, help=help_, description=help_))
    return parser


def main(argv: list[str] | None = None) -> int:
    from socialnav_moe import tracking

    tracking.mark_job_start()  # the job's MLflow run starts here, whenever the stage opens it
    args = build_parser().parse_args(argv)
    module, func = COMMANDS[args.command][0].split(":")
    try:
        ctx = context(args)
        handler = getattr(importlib.import_module(module), func)
        if getattr(args, "shipped", None):
            from socialnav_moe.shipped import unpack_main as handler
        if args.command in TRACKED or getattr(args, "shipped", None):
            result = _tracked(args, ctx, handler)
        else:
            result = handler(args, ctx)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return int(result or 0)
