"""BERTScore's rescaling baseline (Sec. IV-A's BERTScore, rescaled as ``bert_score`` does), computed
once per profile (rule ``bertscore_baseline``, subcommand ``bertscore-baseline``) and read by every
evaluation.

The baseline is ``bert_score``'s own file for models it ships one for (roberta-large, the paper
profile), else the project's: the mean raw P/R/F of unrelated sentence pairs drawn with a fixed
seed from the dialogues of generated scenes (:func:`project_baseline_texts`), so that every run
of a profile shares one baseline whatever its data. ``bertscore_baseline.json`` names the model,
layer and pair count it belongs to; :func:`read_baseline` refuses a file made for others.
"""

from __future__ import annotations

import functools
import sys
from pathlib import Path

from socialnav_moe.context import Context
from socialnav_moe.errors import InputError
from socialnav_moe.settings import EvalSettings


def eval_settings(ctx: Context | None) -> EvalSettings:
    """The evaluation settings of the CLI's context; the defaults of
    :class:`~socialnav_moe.settings.EvalSettings` without a config."""
    return ctx.settings.eval if ctx is not None and ctx.settings is not None else EvalSettings()


def bertscore_layers(settings: EvalSettings) -> int:
    """The BERTScore layer: the configured one, else bert_score's default layer of the model."""
    if settings.bertscore_layers is not None:
        return settings.bertscore_layers
    from bert_score.utils import model2layers

    if settings.bertscore_model not in model2layers:
        raise InputError("config", f"no default layer for {settings.bertscore_model!r}: set "
                         "bertscore_layers", record="eval")
    return model2layers[settings.bertscore_model]


@functools.lru_cache(maxsize=1)
def project_baseline_texts(n_scenes: int = 30, seed: int = 4242) -> tuple[str, ...]:
    """Sentences of the dialogues of ``n_scenes`` generated scenes (a fixed seed)."""
    import numpy as np

    from socialnav_moe.data import conversations, scenes
    from socialnav_moe.data.planner import plan
    from socialnav_moe.evaluate.metrics import _SENTENCE

    rng = np.random.default_rng(seed)
    out: list[str] = []
    for _ in range(n_scenes):
        scene = scenes.sample_scene(rng)
        action, norms = plan(scene, rng)
        turns, _ = conversations.dialogue(scene, action, norms, rng)
        for turn in turns[1::2]:
            out += [s.strip() for s in _SENTENCE.findall(turn["value"]) if s.strip()]
    return tuple(dict.fromkeys(out))


def bert_score_file_baseline(model: str, layers: int) -> dict[str, float] | None:
    """``bert_score``'s shipped English baseline (P, R, F) of a model's layer, if it has one."""
    import csv
    from importlib import resources

    f = resources.files("bert_score").joinpath("rescale_baseline", "en", f"{model}.tsv")
    if not f.is_file():
        return None
    with f.open(encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            if int(row["LAYER"]) == int(layers):
                return {"p": float(row["P"]), "r": float(row["R"]), "f": float(row["F"])}
    return None


def project_baseline(model: str, layers: int, pairs: int = 2000, seed: int = 0) -> dict[str, float]:
    """Mean raw P, R, F1 of ``pairs`` unrelated pairs of :func:`project_baseline_texts`."""
    from socialnav_moe.evaluate.metrics import bertscore_baseline

    return bertscore_baseline(list(project_baseline_texts()), model, layers, pairs, seed)


@functools.lru_cache(maxsize=4)
def rescale_baseline(model: str, layers: int, pairs: int = 2000) -> dict:
    """The rescaling baseline of a BERTScore model and layer, with its ``source``."""
    base = bert_score_file_baseline(model, layers)
    if base is not None:
        return {"source": "bert_score", **base}
    return {"source": "project", **project_baseline(model, layers, pairs)}


def baseline_key(settings: EvalSettings) -> dict:
    """The model, layer and pair count a baseline belongs to."""
    return {"model": settings.bertscore_model, "num_layers": bertscore_layers(settings),
            "pairs": settings.baseline_pairs}


def baseline_record(settings: EvalSettings) -> dict:
    """The rescaling baseline the settings ask for (None where they do not rescale) with its
    :func:`baseline_key`: the content of ``bertscore_baseline.json``."""
    key = baseline_key(settings)
    base = rescale_baseline(key["model"], key["num_layers"], key["pairs"]) if settings.rescale_with_baseline else None
    return {**key, "baseline": base}


def read_baseline(path: str | Path, settings: EvalSettings) -> dict | None:
    """The baseline of a ``bertscore_baseline.json``; an error unless it is the settings' own."""
    from socialnav_moe.io import read_json

    doc, want = read_json(path), baseline_key(settings)
    if not isinstance(doc, dict) or "baseline" not in doc:
        raise InputError(path, "not a bertscore_baseline.json (no baseline key)")
    for key in want:
        if doc.get(key) != want[key]:
            raise InputError(path, f"a baseline for {key} {doc.get(key)!r}, the settings ask for {want[key]!r}")
    if settings.rescale_with_baseline and not doc["baseline"]:
        raise InputError(path, "no baseline in it, and the settings rescale with one")
    return doc["baseline"] if settings.rescale_with_baseline else None


def main(args, ctx: Context) -> int:
    """``bertscore-baseline``: the profile's BERTScore rescaling baseline, once, for every
    evaluation (``bertscore_baseline.json``)."""
    from socialnav_moe.io import write_json
    from socialnav_moe.proc import quiet, set_threads

    set_threads()
    quiet()
    record = baseline_record(eval_settings(ctx))
    write_json(args.out, record)
    base = record["baseline"]
    print(f"bertscore-baseline: {record['model']} layer {record['num_layers']}: "
          + (f"{base['source']} P {base['p']:.4f} R {base['r']:.4f} F {base['f']:.4f}" if base else "no rescaling")
          + f" -> {args.out}", file=sys.stderr)
    return 0
