"""Metrics of one run's predictions (``predictions.jsonl`` -> ``metrics.json``), Sec. IV-A.

Text similarity of the predicted and the annotated action answer, averaged over records:
BERTScore P/R/F1 (rescaled with a baseline), SBERT cosine and SMS
(:mod:`socialnav_moe.evaluate.metrics`). Efficiency: parameters total and active (recorded by
``predict``), ``fps``: frames per second of the action turn at batch size 1 after a warm-up
(the paper's per-frame FPS; ``predict.frame_latency``), and ``fps_batched``: 1 / mean seconds of
the action turn in the batched evaluation (a throughput). Action scores (the action parser of
:mod:`socialnav_moe.evaluate.actions`): exact-action, direction and speed accuracy, and the share
of answers that name no complete action (``unparseable_rate``); with multi-turn predictions also
``truth_history_action_accuracy``, the exact-action accuracy of the answer given the annotated
earlier answers instead of the model's own (``predict.truth_history_answers``); on synthetic data
with a perception turn, ``perception_free_space_accuracy`` (:func:`free_space_accuracy`). On synthetic data (records with
``meta.scene``): the share of predicted actions the social planner accepts (``acceptable_rate``)
and a closed-loop check: the action is executed for ``horizon_s`` seconds in the scene model
(:func:`socialnav_moe.data.scene_model.simulate`), giving collision, personal-space intrusion and
group-cut rates, beside the same rates of the annotated action (``annotated_*``) and of always
moving forward at a moderate speed (``forward_*``). An answer without a direction is executed as
``stop`` (a controller given no usable command stays still) and one without a speed at
``moderate``; unparseable answers are never acceptable.

BERTScore settings come from ``profiles.<p>.eval`` (:class:`~socialnav_moe.settings.EvalSettings`;
unset: the SSR scorer of ``profiles.<p>.metrics``, i.e. the bundled MiniLM at ``ssr_layers``); its
rescaling baseline is :mod:`socialnav_moe.evaluate.rescaling`'s.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from pathlib import Path

from socialnav_moe.context import Context
from socialnav_moe.errors import InputError
from socialnav_moe.evaluate.rescaling import baseline_record, bertscore_layers, eval_settings, read_baseline
from socialnav_moe.evaluate.scene_scores import (
    SAFETY,
    closed_loop_metrics,
    free_space_accuracy,
    mean_or_nan,
    scene_of,
    synthetic,
    truth_action,
)
from socialnav_moe.settings import EvalSettings

REQUIRED_KEYS = ("bertscore_p", "bertscore_r", "bertscore_f1", "sbert_cos", "sms", "params_total",
                 "params_active", "fps", "fps_batched", "action_accuracy", "direction_accuracy", "speed_accuracy",
                 "unparseable_rate", "action_left_out", "recipe", "seed", "profile", "n")
SYNTHETIC_KEYS = ("acceptable_rate", *(f"{who}{k}_rate" for who in ("", "annotated_", "forward_")
                                       for k in SAFETY), "forward_acceptable_rate")
EXTRA_KEYS = ("bertscore", "seconds_mean", "routing", "system", "expert_divergence", "routing_entropy", "moe",
              "per_record")
HISTORY_KEYS = ("truth_history_action_accuracy",)   # multi-turn predictions only
PERCEPTION_KEYS = ("perception_free_space_accuracy",)  # synthetic, with a perception turn


# ----------------------------------------------------------------------------- predictions
def read_predictions(path: str | Path) -> list[dict]:
    """Rows of a ``predictions.jsonl``, checked: one ``InputError`` naming the bad record."""
    from socialnav_moe.io import read_jsonl

    rows = read_jsonl(path, objects=False)
    if not rows:
        raise InputError(path, "no predictions")
    seen = set()
    for n, row in enumerate(rows, start=1):
        label = row["id"] if isinstance(row, dict) and isinstance(row.get("id"), str) else f"record {n}"
        problem = _row_problem(row, seen)
        if problem:
            raise InputError(path, problem, record=label)
        seen.add(row["id"])
    return rows


def _row_problem(row: dict, seen: set) -> str | None:
    if not isinstance(row, dict):
        return "a prediction must be an object"
    for key, kind in (("id", str), ("prediction", str), ("reference", str), ("turns", list)):
        if not isinstance(row.get(key), kind):
            return f"field {key!r} missing or not a {'string' if kind is str else 'list'}"
    if row["id"] in seen:
        return "duplicate id"
    if not isinstance(row.get("truth_history_prediction", ""), str):
        return "field 'truth_history_prediction' must be a string"
    sec = row.get("seconds")
    if isinstance(sec, bool) or not isinstance(sec, (int, float)) or not math.isfinite(sec) or sec < 0:
        return "field 'seconds' missing or not a non-negative number"
    meta = row.get("meta")
    if meta is not None and not isinstance(meta, dict):
        return "field 'meta' must be an object"
    if meta and "scene" in meta:
        try:
            scene_of(meta)
            [tuple(a) for a in meta["acceptable"]]
            meta["action"]["direction"], meta["action"]["speed"]
        except (KeyError, TypeError, ValueError) as exc:
            return f"bad meta (scene, acceptable, action): {exc!r}"
    return None


# ----------------------------------------------------------------------------- text metrics
def bertscore_metrics(preds: list[str], refs: list[str], settings: EvalSettings,
                      baseline: str | Path | None = None) -> dict:
    """Mean BERTScore P, R, F1 (rescaled when configured: with the ``baseline`` file's
    baseline, else one computed here) and the settings used."""
    from socialnav_moe.evaluate.metrics import bertscore

    model, layers = settings.bertscore_model, bertscore_layers(settings)
    base = read_baseline(baseline, settings) if baseline else baseline_record(settings)["baseline"]
    s = bertscore(preds, refs, model, layers, base)
    return {"bertscore_p": mean_or_nan(s["p"]), "bertscore_r": mean_or_nan(s["r"]), "bertscore_f1": mean_or_nan(s["f"]),
            "bertscore": {"model": model, "num_layers": layers, "baseline": base}}


def sbert_metric(preds: list[str], refs: list[str], settings: EvalSettings) -> dict:
    from socialnav_moe.evaluate.metrics import sbert_cos

    return {"sbert_cos": mean_or_nan(sbert_cos(preds, refs, settings.sbert_model))}


def sms_metric(preds: list[str], refs: list[str], settings: EvalSettings) -> dict:
    from socialnav_moe.evaluate.metrics import sms

    values = sms(preds, refs, settings.sbert_model)
    return {"sms": mean_or_nan(values), "per_record_sms": [round(float(v), 6) for v in values]}


# ----------------------------------------------------------------------------- actions
def action_metrics(parsed: list[tuple], truth: list[tuple]) -> dict:
    """Exact-action, direction and speed accuracy over the records whose reference names a full
    action (``action_left_out``: how many do not); share of answers without a full action."""
    from socialnav_moe.evaluate.actions import score

    s = score(parsed, truth)
    return {"action_accuracy": s["exact"], "direction_accuracy": s["direction"],
            "speed_accuracy": s["speed"], "action_left_out": s["left_out"],
            "unparseable_rate": mean_or_nan(d is None or v is None for d, v in parsed)}


def per_record(rows: list[dict], sms_values: list[float], parsed: list[tuple], truth: list[tuple]) -> dict:
    """The per-scene scores that paired comparisons of two models need (the same test scenes):
    each record's ``id``, SMS and exact-action hit (1 / 0; None when its reference names no
    full action)."""
    from socialnav_moe.evaluate.actions import exact_hits

    return {"id": [r["id"] for r in rows], "sms": sms_values, "action": exact_hits(parsed, truth)}


# ----------------------------------------------------------------------------- efficiency
def fps(rows: list[dict]) -> float | None:
    """1 / mean seconds of generating the action answer in the batched run (a throughput; None
    when no time was recorded)."""
    mean = mean_or_nan(r["seconds"] for r in rows)
    return 1.0 / mean if mean > 0 else None


def frame_fps(system: dict) -> float | None:
    """The per-frame FPS of the action turn at batch size 1 (``system.frame_latency``), None
    when it was not measured (API baselines, ``--fps-frames 0``)."""
    return (system.get("frame_latency") or {}).get("fps")


def moe_metrics(rows: list[dict]) -> dict:
    """Has MoE fine-tuning changed the model? ``expert_divergence``: the mean over MoE layers of
    the experts' relative weight distance (``system.moe``; 0: still copies of one FFN);
    ``routing_entropy``: the mean over MoE layers of the entropy (nats) of the share of generated
    tokens each expert took, over every record (0: one expert takes all; log E: an even split).
    Both None for a dense model; ``moe``: the per-layer values."""
    from socialnav_moe.model.moe import routing_entropy

    divergence = [d for d in ((rows[0].get("system") or {}).get("moe") or {}).get("expert_divergence", [])
                  if d is not None] if rows else []
    layers = [r["routing_layers"] for r in rows if r.get("routing_layers")]
    totals = [[sum(col) for col in zip(*per_layer)] for per_layer in zip(*layers)] if layers else []
    entropy = [routing_entropy(t) for t in totals]
    return {"expert_divergence": mean_or_nan(divergence) if divergence else None,
            "routing_entropy": mean_or_nan(entropy) if entropy else None,
            "moe": {"expert_divergence": divergence, "routing_entropy": entropy} if divergence or entropy else None}


def routing_summary(rows: list[dict]) -> dict[str, list[float]] | None:
    """Mean expert shares per turn kind over the records that carry ``routing``."""
    per_kind: dict[str, list[list[float]]] = {}
    for r in rows:
        for kind, shares in (r.get("routing") or {}).items():
            per_kind.setdefault(kind, []).append(shares)
    if not per_kind:
        return None
    return {k: [round(mean_or_nan(col), 6) for col in zip(*v)] for k, v in per_kind.items()}


# ----------------------------------------------------------------------------- all together
def score_rows(rows: list[dict], settings: EvalSettings, *, recipe: str | None = None,
               seed: int | None = None, profile: str | None = None,
               baseline: str | Path | None = None) -> dict:
    """``metrics.json`` of prediction rows (see the module docstring for the keys)."""
    from socialnav_moe.evaluate.actions import parse_action

    preds, refs = [r["prediction"] for r in rows], [r["reference"] for r in rows]
    system = rows[0].get("system") or {}
    parsed = [parse_action(p) for p in preds]
    out = {"recipe": recipe, "seed": seed, "profile": profile, "n": len(rows),
           "params_total": system.get("params_total"), "params_active": system.get("params_active"),
           "fps": frame_fps(system), "fps_batched": fps(rows),
           "seconds_mean": mean_or_nan(r["seconds"] for r in rows),
           "routing": routing_summary(rows), "system": system, **moe_metrics(rows)}
    out.update(bertscore_metrics(preds, refs, settings, baseline))
    for metric in (sbert_metric, sms_metric):
        out.update(metric(preds, refs, settings))
    truth = [truth_action(r) for r in rows]
    out.update(action_metrics(parsed, truth))
    out["per_record"] = per_record(rows, out.pop("per_record_sms"), parsed, truth)
    if rows and all("truth_history_prediction" in r for r in rows):
        given = [parse_action(r["truth_history_prediction"]) for r in rows]
        out["truth_history_action_accuracy"] = action_metrics(given, truth)["action_accuracy"]
    if synthetic(rows):
        out.update(closed_loop_metrics(parsed, rows, settings.horizon_s))
        free = free_space_accuracy(rows)
        if free is not None:
            out["perception_free_space_accuracy"] = free
    return out


def log_metrics(metrics: dict, profile: str, params: dict) -> None:
    """One MLflow run (rule ``evaluate``) with the numeric metrics."""
    from socialnav_moe import tracking

    with tracking.run("evaluate", profile, params=params, recipe=metrics.get("recipe"),
                      seed=metrics.get("seed")) as ml:
        ml.log_metrics({k: float(v) for k, v in metrics.items()
                        if isinstance(v, (int, float)) and not isinstance(v, bool)
                        and v is not None and math.isfinite(v) and k != "seed"})


def _summary(m: dict) -> str:
    keys = ("n", "action_accuracy", "bertscore_f1", "sbert_cos", "sms", "fps", "acceptable_rate",
            "collision_rate")
    return ", ".join(f"{k} {m[k]:.3f}" if isinstance(m.get(k), float) else f"{k} {m.get(k)}"
                     for k in keys if k in m)


def main(args, ctx: Context) -> int:
    """``score``: predictions.jsonl -> metrics.json (logged to MLflow when ``ctx.explicit``)."""
    from socialnav_moe.io import write_json
    from socialnav_moe.proc import quiet, set_threads

    set_threads()
    quiet()
    profile = ctx.profile
    rows = read_predictions(args.predictions)
    metrics = score_rows(rows, eval_settings(ctx), recipe=args.recipe, seed=args.seed, profile=profile,
                         baseline=args.baseline)
    write_json(args.out, metrics)
    if ctx.explicit:
        log_metrics(metrics, profile, {"predictions": args.predictions, "rule": "score"})
    print(f"score: {_summary(metrics)} -> {args.out}", file=sys.stderr)
    return 0


def evaluate_main(args, ctx: Context) -> int:
    """``evaluate``: predict then score in one process; DIR/predictions.jsonl, DIR/metrics.json
    (logged to MLflow when ``ctx.explicit``)."""
    from socialnav_moe.evaluate import predict
    from socialnav_moe.io import write_json, write_jsonl
    from socialnav_moe.proc import Timer, quiet, set_threads

    timer = Timer()
    set_threads()
    quiet()
    profile, settings = ctx.profile, eval_settings(ctx)
    timer.mark("start")
    rows = predict.run(args.model, args.data, action_re=ctx.action_regex, **predict.predict_args(args))
    timer.mark("predict")
    metrics = score_rows(rows, settings, recipe=args.recipe, seed=args.seed, profile=profile,
                         baseline=args.baseline)
    timer.mark("score")
    out = Path(args.out)
    write_jsonl(out / "predictions.jsonl", rows)
    write_json(out / "metrics.json", metrics)
    timer.mark("save")
    if ctx.explicit:
        log_metrics(metrics, profile, {"model": args.model, "data": args.data, "turns": args.turns,
                                       "cache": not args.no_cache, "eval": dataclasses.asdict(settings),
                                       "blank_images": args.blank_images})
    timer.report("evaluate")
    print(f"evaluate: {_summary(metrics)} -> {out}", file=sys.stderr)
    return 0
