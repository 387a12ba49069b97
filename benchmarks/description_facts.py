"""Which facts a model's own description gets right (issue 14, item 2: where own-history
accuracy is lost).

    python benchmarks/description_facts.py PREDICTIONS.jsonl [...] [--out FILE]

Reads the ``predictions.jsonl`` of an evaluation (each record's ``turns``: the model's own
``answer`` and the annotated ``reference`` of every turn), parses the perception and prediction
answers of both with ``stated_parse.parse`` and scores, per fact, the share of test scenes
where the model states what the annotation states:

* scene: ``setting``, ``people`` and ``obstacles`` (how many are named), ``free_space`` (the
  open moves), ``norms`` (the reasoning answer's norms), ``all_stated`` (every fact at once);
* the nearest person (the first one named; scenes where both name one): ``bearing``, ``side``,
  ``distance``, ``walking``, ``facing``, ``crossing``, ``forecast``;
* the first obstacle named (scenes where both name one): ``bearing``, ``side``, ``distance``,
  ``kind``.

Set beside ``visibility.py --tower`` (what the tower's features carry), it tells whether a fact
is lost in the tower or between the projector and the words. Writes
``benchmarks/results/description_facts.json`` (per file, and pooled over the files).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

if str(Path(__file__).resolve().parent) not in sys.path:
    sys.path.insert(0, str(Path(__file__).resolve().parent))
from stated_parse import STATED_KINDS, parse, signature  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "description_facts.json"
PERSON_KEYS = ("bearing", "side", "distance", "walking", "facing", "crossing", "forecast")
OBSTACLE_KEYS = ("bearing", "side", "distance", "what")


def _answers(record: dict, key: str) -> dict[str, str]:
    return {t["kind"]: t[key] for t in record.get("turns", []) if t.get("kind") in STATED_KINDS}


def compare(own: dict, ref: dict) -> dict[str, bool]:
    """Fact -> agreement of two parsed descriptions (``stated_parse.parse``); a nearest-person
    or obstacle fact is left out where either description names none."""
    def people(f):
        return [e for e in f["entities"] if e["kind"] != "obstacle"]

    def obstacles(f):
        return [e for e in f["entities"] if e["kind"] == "obstacle"]

    out = {"setting": own["setting"] == ref["setting"],
           "people": len(people(own)) == len(people(ref)),
           "obstacles": len(obstacles(own)) == len(obstacles(ref)),
           "free_space": own["free"] == ref["free"],
           "norms": own["norms"] == ref["norms"],
           "all_stated": signature(own) == signature(ref)}
    if people(own) and people(ref):
        a, b = people(own)[0], people(ref)[0]
        out.update({f"person_{k}": a.get(k) == b.get(k) for k in PERSON_KEYS})
    if obstacles(own) and obstacles(ref):
        a, b = obstacles(own)[0], obstacles(ref)[0]
        out.update({f"obstacle_{'kind' if k == 'what' else k}": a.get(k) == b.get(k)
                    for k in OBSTACLE_KEYS})
    return out


def score(records: list[dict]) -> dict:
    """Per fact: the share of records whose own answers agree with the references, and n."""
    hits, seen = Counter(), Counter()
    for rec in records:
        for fact, ok in compare(parse(_answers(rec, "answer")),
                                parse(_answers(rec, "reference"))).items():
            seen[fact] += 1
            hits[fact] += ok
    return {f: {"accuracy": round(hits[f] / seen[f], 4), "n": seen[f]} for f in seen}


def _read(path: Path) -> list[dict]:
    records = []
    for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as e:
            raise SystemExit(f"{path}: line {i}: not JSON ({e.msg})") from None
        if not any(t.get("kind") in STATED_KINDS for t in rec.get("turns", [])):
            raise SystemExit(f"{path}: line {i}: no perception/prediction/reasoning turn "
                             "(a multi-turn evaluation's predictions.jsonl is needed)")
        records.append(rec)
    return records


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("predictions", nargs="+", help="predictions.jsonl of multi-turn evaluations")
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)
    files = {p: _read(Path(p)) for p in args.predictions}
    result = {"files": {p: score(recs) for p, recs in files.items()},
              "pooled": score([r for recs in files.values() for r in recs]),
              "command": "python benchmarks/description_facts.py " + " ".join(
                  argv if argv is not None else sys.argv[1:])}
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_suffix(".tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    tmp.replace(out)
    print(f"{'fact':20s} {'own = annotated':>15s} {'n':>5s}   (pooled over {len(files)} file(s))")
    for fact, v in result["pooled"].items():
        print(f"{fact:20s} {v['accuracy']:15.3f} {v['n']:5d}")
    print(f"-> {out}")
    return result


if __name__ == "__main__":
    main()
