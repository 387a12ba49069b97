"""The command-line arguments that several subcommands share (``socialnav_moe.cli`` registers
the subcommands; each adder takes the subcommand's parser)."""

from __future__ import annotations

import argparse


def profile(p: argparse.ArgumentParser, required: bool = True) -> None:
    p.add_argument("--config", default=None,
                   help="config file (default: ./config.yaml" + ("" if required else ", if present") + ")")
    p.add_argument("--profile", default=None, help="profile (default: the config's `profile`)")


def out(p, what: str = "model folder to write") -> None:
    p.add_argument("--out", required=True, help=what)


def seed(p, default=None):
    p.add_argument("--seed", type=int, required=default is None, default=default,
                   help="random seed" + ("" if default is None else f" (default: {default})"))


def max_steps(p):
    p.add_argument("--max-steps", type=int, default=None,
                   help="stop after this many optimiser steps (tests, profiling)")


def turns(p):
    p.add_argument("--turns", default="multi", choices=["multi", "single"],
                   help="multi: the whole dialogue (training: one sample; inference: every question "
                        "in order, own answers as history); single: each question/answer pair alone")


def split(p):
    """The test records and how they are asked: data, split, turns, blank images."""
    p.add_argument("--data", required=True, help="dataset folder (<split>.jsonl, images/)")
    p.add_argument("--split", default="test")
    turns(p)
    p.add_argument("--blank-images", action="store_true", help="feed a constant grey image")


def training(p, init: str, writes: str = "model folder to write"):
    """What every training stage after Step I takes: the model to start from, the dialogues, how
    they are turned into samples, the seed, the output, the recipe (MLflow tag), a step cap."""
    p.add_argument("--init", required=True, help=f"model folder to start from ({init})")
    p.add_argument("--data", required=True, help="dataset folder (train.jsonl, images/)")
    turns(p)
    seed(p)
    out(p, writes)
    p.add_argument("--recipe", default=None, help="recipe slug (MLflow tag)")
    max_steps(p)


def vision_frozen(p):
    p.add_argument("--vision-frozen", default="true", choices=["true", "false"],
                   help="true: keep the vision tower frozen (default); false: train it")


def predict(p):
    p.add_argument("--model", required=True, help="model folder")
    split(p)
    p.add_argument("--no-cache", action="store_true",
                   help="re-encode the whole context every turn (no key/value cache reuse)")
    p.add_argument("--batch-size", type=int, default=60, help="dialogues generated together (default: 60)")
    p.add_argument("--max-new-tokens", type=int, default=64, help="cap of the action answer (default: 64)")
    p.add_argument("--history-max-new-tokens", type=int, default=128,
                   help="cap of every other answer (default: 128)")
    p.add_argument("--fps-frames", type=int, default=8,
                   help="action turns timed one at a time after a warm-up, for the per-frame FPS "
                        "of Table I (default: 8; 0: none)")


def run(p):
    p.add_argument("--recipe", default=None, help="recipe slug (metrics.json, MLflow tag)")
    p.add_argument("--seed", type=int, default=None, help="seed of the run (metrics.json, MLflow tag)")
    p.add_argument("--baseline", default=None, help="BERTScore's rescaling baseline, from "
                   "bertscore-baseline (default: computed here)")
