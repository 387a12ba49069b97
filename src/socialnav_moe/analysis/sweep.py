"""``sweep``: one setting's candidate values, each trained and scored on the validation split.

    python -m socialnav_moe sweep --set profiles.tiny.train.moeft.epochs=2,3,4 --seeds 0 1 \
        --eval-data results/tiny/data/original --out results/tiny/sweeps/moeft-epochs \
        -- moeft --init results/tiny/.../gspo-ssr/model --data results/tiny/data/augmented \
           --experts 4 --top-k 1

For each value and seed: a copy of the config with the setting changed
(``OUT/<value>/config.yaml``), the stage after ``--`` run on it (``python -m socialnav_moe
STAGE ... --config COPY --seed S --out OUT/<value>/seed<S>/run``), and the model it wrote
evaluated on ``val.jsonl`` of ``--eval-data`` (``evaluate --split val``), never on test scenes.
``OUT/sweep.json`` keeps every run's validation metrics, each value's mean over the seeds and
the value with the highest mean exact-action accuracy (SMS breaks ties); the table is printed.
This is how a setting of a profile is chosen (docs/experiments.md).

A setting of an earlier stage is read through the stages after it: ``STAGE ARGS :: STAGE2
ARGS`` runs a chain, each later stage with ``--init`` the model of the one before (its folders
``run``, ``run2``, ...), and the last model is scored. ``--score probe-lm --tokenizer T`` scores
a language model of ``pretrain-lm`` instead (``probe-lm --split val``: the action from the
annotated earlier answers, text only), ranked by action, then direction accuracy. ``{seed}`` in
a stage's arguments is the run's seed: ``--init .../seed{seed}/...`` starts each seed from its own
model upstream.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import yaml

from socialnav_moe.errors import InputError
from socialnav_moe.io import read_json, write_json

# the metrics each score records, the first two ranking the values
METRICS = {"evaluate": ("action_accuracy", "sms", "bertscore_f1"),
           "probe-lm": ("action_accuracy", "direction_accuracy", "speed_accuracy")}


def parse_setting(text: str) -> tuple[list[str], list]:
    """``dotted.key=v1,v2`` -> (the key's path, the values as YAML reads them)."""
    key, sep, values = text.partition("=")
    if not sep or not key or not values:
        raise InputError("--set", f"expected KEY=VALUE[,VALUE...], got {text!r}")
    return key.split("."), [yaml.safe_load(v) for v in values.split(",")]


def with_setting(cfg: dict, path: list[str], value) -> dict:
    """A deep copy of ``cfg`` with ``path`` set to ``value`` (the path must exist but its leaf)."""
    import copy

    out = copy.deepcopy(cfg)
    node = out
    for key in path[:-1]:
        if not isinstance(node.get(key), dict):
            raise InputError("--set", f"no section {'.'.join(path[:path.index(key) + 1])} in the config")
        node = node[key]
    node[path[-1]] = value
    return out


def model_folder(run: Path) -> Path:
    """The model a stage wrote to ``--out run``: the folder itself, or its ``model/``."""
    for path in (run, run / "model"):
        if (path / "config.json").is_file():
            return path
    raise InputError(run, "the stage wrote no model (config.json) here")


def best(means: dict[str, dict], score: str = "evaluate") -> str:
    """The value with the highest mean of the score's first metric (action accuracy), then of
    its second (SMS; probe-lm: direction accuracy); the first listed on a tie."""
    first, second = METRICS[score][:2]
    return max(means, key=lambda v: (means[v][first], means[v][second]))


def split_chain(stage: list[str]) -> list[list[str]]:
    """``STAGE ARGS :: STAGE2 ARGS ...`` -> one argument list per stage (none empty)."""
    chain, current = [], []
    for word in [*stage, "::"]:
        if word != "::":
            current.append(word)
            continue
        if not current:
            raise InputError("sweep", "an empty stage in the chain (STAGE ARGS :: STAGE ARGS)")
        chain.append(current)
        current = []
    return chain


def _run(cmd: list[str], log: Path) -> None:
    log.parent.mkdir(parents=True, exist_ok=True)
    with open(log, "wb") as fh:
        code = subprocess.call(cmd, stdout=fh, stderr=subprocess.STDOUT)
    if code:
        raise InputError(log, f"{' '.join(cmd[2:4])} failed (exit {code}); its output is in this log")


def run_chain(py: list[str], chain: list[list[str]], common: list[str], seed: int, folder: Path) -> Path:
    """Run the chain's stages in ``folder`` (``run``, ``run2``, ...), ``{seed}`` in their
    arguments replaced by the seed: the last model."""
    model = None
    for i, stage in enumerate(chain, start=1):
        run = folder / ("run" if i == 1 else f"run{i}")
        init = ["--init", str(model)] if model is not None else []
        words = [w.replace("{seed}", str(seed)) for w in stage]
        _run([*py, *words, *init, *common, "--seed", str(seed), "--out", str(run)], folder / f"stage{i}.log")
        model = model_folder(run)
    return model


def score_model(py: list[str], args, common: list[str], model: Path, seed: int, folder: Path) -> dict:
    """The model's validation metrics (``evaluate`` or ``probe-lm``, ``--split val``)."""
    if args.score == "probe-lm":
        out = folder / "val.json"
        _run([*py, "probe-lm", *common, "--lm", str(model), "--tokenizer", args.tokenizer,
              "--data", args.eval_data, "--split", "val", "--out", str(out)], folder / "probe.log")
        return read_json(out)
    _run([*py, "evaluate", *common, "--model", str(model), "--data", args.eval_data, "--split", "val",
          "--seed", str(seed), "--out", str(folder / "val")], folder / "evaluate.log")
    return read_json(folder / "val" / "metrics.json")


def main(args, ctx) -> int:
    """``sweep``: see the module docstring."""
    from socialnav_moe import config

    stage = list(args.stage)
    if stage and stage[0] == "--":
        stage = stage[1:]
    if not stage:
        raise InputError("sweep", "name the stage to run after --, with its arguments")
    if args.score == "probe-lm" and not args.tokenizer:   # before any stage runs, not after the first
        raise InputError("sweep", "--score probe-lm needs --tokenizer")
    chain, metrics = split_chain(stage), METRICS[args.score]
    path, values = parse_setting(args.set)
    cfg, out = config.load(ctx.config_file), Path(args.out)
    py = [sys.executable, "-m", "socialnav_moe"]
    runs, means = [], {}
    for value in values:
        label = str(value)
        folder = out / label
        folder.mkdir(parents=True, exist_ok=True)
        copy = folder / "config.yaml"
        copy.write_text(yaml.safe_dump(with_setting(cfg, path, value), sort_keys=False))
        config.load(copy)  # the changed config is still valid
        common = ["--config", str(copy), "--profile", ctx.profile]
        for seed in args.seeds:
            run = folder / f"seed{seed}"
            m = score_model(py, args, common, run_chain(py, chain, common, seed, run), seed, run)
            runs.append({"value": value, "seed": seed, **{k: m[k] for k in metrics}, "n": m["n"]})
            print(f"sweep {args.set.split('=')[0]}={label} seed {seed}: "
                  + ", ".join(f"{k} {m[k]:.3f}" for k in metrics), file=sys.stderr)
        mine = [r for r in runs if r["value"] == value]
        means[label] = {k: sum(r[k] for r in mine) / len(mine) for k in metrics}
    chosen = best(means, args.score)
    write_json(out / "sweep.json", {"setting": ".".join(path), "stages": chain, "score": args.score,
                                    "seeds": list(args.seeds), "split": "val", "runs": runs, "means": means,
                                    "best": chosen})
    print(f"{'value':>12} " + " ".join(f"{k:>18}" for k in metrics), file=sys.stderr)
    for label, m in means.items():
        mark = "  <- best" if label == chosen else ""
        print(f"{label:>12} " + " ".join(f"{m[k]:18.3f}" for k in metrics) + mark, file=sys.stderr)
    return 0
