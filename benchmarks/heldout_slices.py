"""Action accuracy on two slices of the test scenes: those the configuration was chosen on, and
those it never saw.

Until commit ``8717c39`` the tiny test split had 200 scenes, and every configuration choice of
issue 14 (renderer, planner, dialogue wording, epochs, learning rates) was compared on them.
With ``n_test: 500`` the first 200 scenes are the same (scene ``i`` depends on ``(seed, i)``
only) and scenes 200-499 are new: a model's accuracy on them is the one no choice was fitted to.

    python benchmarks/heldout_slices.py RUN/metrics.json [...] [--split 200] [--data TEST.jsonl]

reads each evaluation's ``per_record`` (``id``, ``action``), prints the action accuracy on
``test-0000`` to ``test-(split-1)`` and on the rest, their difference with a 95% Wald interval
(independent scenes), and the mean over the files given (e.g. the seeds of one recipe); writes
the JSON to ``--out``.

The two slices need not hold the same actions. With ``--data`` (the test file, for each scene's
annotated action) it also gives ``mix_expected``: the chosen-on slice's accuracy per annotated
action, weighted by the unseen slice's share of each action. Where ``mix_expected`` is near the
unseen accuracy, the gap between the slices is their mix of actions, not a fit to the first ones.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))

from socialnav_moe.errors import InputError  # noqa: E402
from socialnav_moe.io import read_json, read_jsonl_lines, write_json  # noqa: E402


def scene_index(rid: str) -> int:
    """``test-0042`` -> 42."""
    split, _, num = rid.partition("-")
    if split != "test" or not num.isdigit():
        raise ValueError(f"not a test-scene id: {rid!r}")
    return int(num)


def slices(ids: list[str], correct: list[float], split: int) -> dict:
    """Accuracy on scenes ``< split`` (``chosen_on``) and ``>= split`` (``unseen``), and the
    unseen-minus-chosen difference with its 95% Wald interval. A scene whose hit is None (its
    reference names no full action) is left out, as ``action_accuracy`` leaves it out."""
    parts: dict[str, list[float]] = {"chosen_on": [], "unseen": []}
    for rid, c in zip(ids, correct):
        if c is not None:
            parts["chosen_on" if scene_index(rid) < split else "unseen"].append(float(c))
    out = {k: {"n": len(v), "accuracy": statistics.fmean(v) if v else None} for k, v in parts.items()}
    if all(parts.values()):
        p1, p2 = out["chosen_on"]["accuracy"], out["unseen"]["accuracy"]
        half = 1.96 * math.sqrt(p1 * (1 - p1) / len(parts["chosen_on"]) + p2 * (1 - p2) / len(parts["unseen"]))
        out["difference"] = {"value": p2 - p1, "ci95": [p2 - p1 - half, p2 - p1 + half]}
    return out


def mix_expected(ids: list[str], correct: list[float], labels: dict[str, str], split: int) -> float | None:
    """The chosen-on slice's accuracy per annotated action, weighted by the unseen slice's share
    of each action (a direct standardisation). An action the chosen-on slice lacks gets that
    slice's overall accuracy. None where either slice is empty."""
    chosen: dict[str, list[float]] = {}
    unseen: list[str] = []
    for rid, c in zip(ids, correct):
        if c is None:
            continue
        if scene_index(rid) < split:
            chosen.setdefault(labels[rid], []).append(float(c))
        else:
            unseen.append(labels[rid])
    if not chosen or not unseen:
        return None
    overall = statistics.fmean(c for v in chosen.values() for c in v)
    return statistics.fmean(statistics.fmean(chosen[a]) if a in chosen else overall for a in unseen)


def read_labels(path: Path) -> dict[str, str]:
    """Each test scene's annotated action (``meta.action``) as ``"direction, speed"``."""
    labels = {}
    for line, rec in read_jsonl_lines(path):
        meta = rec.get("meta")
        act = meta.get("action") if isinstance(meta, dict) else None
        if not isinstance(act, dict) or "id" not in rec:
            raise InputError(path, "no id or meta.action", record=line)
        labels[rec["id"]] = f"{act.get('direction')}, {act.get('speed')}"
    return labels


def read_run(path: Path) -> tuple[list[str], list[float]]:
    doc = read_json(path)
    pr = doc.get("per_record") if isinstance(doc, dict) else None
    if not isinstance(pr, dict) or not isinstance(pr.get("id"), list) or not isinstance(pr.get("action"), list):
        raise InputError(path, "no per_record {id, action} (not an evaluation's metrics.json)")
    if len(pr["id"]) != len(pr["action"]):
        raise InputError(path, "per_record id and action differ in length")
    return pr["id"], pr["action"]


def _f(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("metrics", nargs="+", type=Path)
    ap.add_argument("--split", type=int, default=200, help="first test scene not used for choices")
    ap.add_argument("--data", type=Path, help="the test file (annotated actions) for mix_expected")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/heldout_slices.json")
    args = ap.parse_args(argv)
    labels = read_labels(args.data) if args.data else None
    runs = {}
    for p in args.metrics:
        ids, correct = read_run(p)
        runs[str(p)] = slices(ids, correct, args.split)
        if labels is not None:
            missing = next((i for i in ids if i not in labels), None)
            if missing is not None:
                raise InputError(p, f"scene {missing} is not in {args.data}")
            runs[str(p)]["unseen"]["mix_expected"] = mix_expected(ids, correct, labels, args.split)
    mean = {k: statistics.fmean(vals) if (vals := [r[k]["accuracy"] for r in runs.values()
                                                   if r[k]["accuracy"] is not None]) else None
            for k in ("chosen_on", "unseen")}
    if labels is not None:
        got = [r["unseen"]["mix_expected"] for r in runs.values() if r["unseen"]["mix_expected"] is not None]
        mean["unseen_mix_expected"] = statistics.fmean(got) if got else None
    result = {"split": args.split, "runs": runs, "mean": mean}
    for path, r in runs.items():
        d = r.get("difference")
        tail = (f"  unseen - chosen {d['value']:+.3f} [{d['ci95'][0]:+.3f}, {d['ci95'][1]:+.3f}]" if d else "")
        if "mix_expected" in r["unseen"]:
            tail += f"  expected from the action mix {_f(r['unseen']['mix_expected'])}"
        print(f"{path}: chosen-on {_f(r['chosen_on']['accuracy'])} (n={r['chosen_on']['n']}), "
              f"unseen {_f(r['unseen']['accuracy'])} (n={r['unseen']['n']}){tail}")
    mix = f", expected from the action mix {_f(mean['unseen_mix_expected'])}" if labels is not None else ""
    print(f"mean over {len(runs)}: chosen-on {_f(mean['chosen_on'])}, unseen {_f(mean['unseen'])}{mix}")
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
