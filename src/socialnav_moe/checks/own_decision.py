"""``check-own-decision``: is the own-history action lost in what the model says it sees, or
in what it decides from that?

    python -m socialnav_moe check-own-decision PREDICTIONS.jsonl [...] --out FILE

Reads the ``predictions.jsonl`` of multi-turn evaluations. For every test scene it parses the
model's *own* perception, prediction and reasoning answers (:func:`.parse.parse`) and runs the
planner's decision on them exactly as ``check-stated-facts``'s ``rules_stated_only`` does on
the annotated answers (``decide.decide(..., geometry=False)``): the action the model's own
description implies. On the annotated answers that rule recovers the label for most scenes
(``check-stated-facts`` measures how many), so it stands for a decider that reads the
description well. Each scene then falls in one of five kinds:

* ``correct``: the model's action (``prediction``, parsed as the evaluation parses it) is the
  reference action;
* ``follows_wrong_description``: wrong, and it is the action its own description implies, which
  is wrong too: a perception (or prediction, or norm) error carried into the action;
* ``ignores_right_description``: wrong, although its own description implies the reference
  action: a decision error;
* ``neither``: wrong, and its description implies a third action;
* ``unscored``: the reference names no full action (left out, as ``action_accuracy`` does).

``described_accuracy`` is the share of scored scenes whose own description implies the
reference action: what the model would get with a perfect decider on its own words. Set beside
the action accuracy, it says which half of the chain to work on. Each file is reported on all
its scenes and per reference action. ``described_if`` is the described accuracy with one part
of the parsed description taken from the annotation (:data:`ANNOTATED_PARTS`: the free space,
the norms, both, the people and obstacles): what stating that part right would be worth.
``misdescribed`` names the facts behind the wrong implied actions: over the scenes whose own
description implies a wrong action, the share whose description states each fact otherwise
than the annotation (``description.compare``). Writes ``--out``.
"""

from __future__ import annotations

import statistics
from collections import Counter
from pathlib import Path

from socialnav_moe.checks.decide import decide
from socialnav_moe.checks.description import compare, read_predictions, turn_answers
from socialnav_moe.checks.parse import parse
from socialnav_moe.evaluate.actions import complete, parse_action
from socialnav_moe.io import write_json

KINDS = ("correct", "follows_wrong_description", "ignores_right_description", "neither")
# Parts of the parsed description (:func:`.parse.parse`'s keys) that ``described_if`` takes from
# the annotation instead, one set at a time
ANNOTATED_PARTS = {"free_space": ("free",), "norms": ("norms",), "free_space+norms": ("free", "norms"),
                   "people_and_obstacles": ("entities",)}



def kind(own: tuple, implied: tuple, truth: tuple) -> str:
    """Which of :data:`KINDS` a scene is (``unscored`` when ``truth`` is not a full action)."""
    if not complete(truth):
        return "unscored"
    if complete(own) and tuple(own) == tuple(truth):
        return "correct"
    if tuple(implied) == tuple(truth):
        return "ignores_right_description"
    if complete(own) and tuple(own) == tuple(implied):
        return "follows_wrong_description"
    return "neither"


def classify(record: dict) -> dict:
    """The model's action, the action its own description implies, the reference, the kind, and
    the facts its description states otherwise than the annotation (``description.compare``)."""
    own = parse_action(record["prediction"])
    truth = parse_action(record["reference"])
    said, annotated = parse(turn_answers(record, "answer")), parse(turn_answers(record, "reference"))
    implied, _, _ = decide(said, geometry=False)
    wrong = sorted(f for f, ok in compare(said, annotated).items() if not ok and f != "all_stated")
    implied_if = {name: list(decide({**said, **{k: annotated[k] for k in keys}}, geometry=False)[0])
                  for name, keys in ANNOTATED_PARTS.items()}
    return {"id": record["id"], "own": list(own), "implied": list(implied), "truth": list(truth),
            "kind": kind(own, implied, truth), "wrong_facts": wrong, "implied_if": implied_if}


def misdescribed(rows: list[dict]) -> dict:
    """The scored scenes whose own description implies a wrong action: how many, and per fact
    the share of them whose description states that fact wrong (the most frequent first)."""
    bad = [r for r in rows if r["kind"] != "unscored" and tuple(r["implied"]) != tuple(r["truth"])]
    counts = Counter(f for r in bad for f in r["wrong_facts"])
    return {"n": len(bad), "facts": {f: c / len(bad) for f, c in counts.most_common()}}


def summarise(rows: list[dict]) -> dict:
    """Shares of :data:`KINDS` over the scored scenes, the action and described accuracies."""
    scored = [r for r in rows if r["kind"] != "unscored"]
    n = len(scored)
    counts = Counter(r["kind"] for r in scored)
    out = {"n": n, "unscored": len(rows) - n}
    if not n:
        return {**out, "action_accuracy": None, "described_accuracy": None,
                **dict.fromkeys(KINDS), "described_if": dict.fromkeys(ANNOTATED_PARTS)}
    return {**out, "action_accuracy": counts["correct"] / n,
            "described_accuracy": sum(tuple(r["implied"]) == tuple(r["truth"]) for r in scored) / n,
            **{k: counts[k] / n for k in KINDS},
            "described_if": {name: sum(tuple(r["implied_if"][name]) == tuple(r["truth"]) for r in scored) / n
                             for name in ANNOTATED_PARTS}}


def report(rows: list[dict]) -> dict:
    """:func:`summarise` on every scene and per reference action (``per_action``, the most
    frequent first)."""
    by_action: dict[str, list[dict]] = {}
    for r in rows:
        if r["kind"] != "unscored":
            by_action.setdefault(", ".join(r["truth"]), []).append(r)
    ranked = sorted(by_action.items(), key=lambda kv: -len(kv[1]))    # stable: ties keep order
    return {"slices": {"all": summarise(rows)}, "per_action": {a: summarise(rs) for a, rs in ranked},
            "misdescribed": misdescribed(rows)}


def _f(v: float | None) -> str:
    return "  n/a" if v is None else f"{v:5.3f}"


def main(args, ctx) -> int:
    files = {p: [classify(r) for r in read_predictions(Path(p))] for p in args.predictions}
    result = {"files": {p: report(rows) for p, rows in files.items()}}
    if len(files) > 1:
        result["mean"] = {k: statistics.fmean(r["slices"]["all"][k] for r in result["files"].values())
                          for k in ("action_accuracy", "described_accuracy", *KINDS)}
    write_json(args.out, result)
    head = f"{'':24s} {'n':>4s} {'action':>6s} {'descr.':>6s} " + " ".join(
        f"{k[:12]:>12s}" for k in KINDS[1:])
    for p, rep in result["files"].items():
        print(p)
        print(head)
        for name, s in [*rep["slices"].items(), *rep["per_action"].items()]:
            print(f"{name:24s} {s['n']:4d} {_f(s['action_accuracy']):>6s} "
                  f"{_f(s['described_accuracy']):>6s} "
                  + " ".join(f"{_f(s[k]):>12s}" for k in KINDS[1:]))
        whole = rep["slices"]["all"]["described_if"]
        print("described accuracy with the annotation's " + ", ".join(
            f"{name} {_f(v)}" for name, v in whole.items()))
        mis = rep["misdescribed"]
        print(f"own description implies a wrong action in {mis['n']} scenes; stated wrong there: "
              + ", ".join(f"{f} {v:.2f}" for f, v in list(mis["facts"].items())[:5]))
    print(f"-> {args.out}")
    return 0
