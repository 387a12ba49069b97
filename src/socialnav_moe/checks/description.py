"""``check-description``: which facts a model's own description gets right.

    python -m socialnav_moe check-description PREDICTIONS.jsonl [...] --out FILE

Reads the ``predictions.jsonl`` of an evaluation (each record's ``turns``: the model's own
``answer`` and the annotated ``reference`` of every turn), parses the perception and prediction
answers of both with :func:`.parse.parse` and scores, per fact, the share of test scenes
where the model states what the annotation states:

* scene: ``setting``, ``people`` and ``obstacles`` (how many are named), ``free_space`` (the
  open moves), ``norms`` (the reasoning answer's norms), ``all_stated`` (every fact at once);
* each move (scenes whose annotation names the open moves one by one): ``room_move_forward``,
  ``room_slight_left``, ... (the description says the move has room, or not, as the annotation
  does);
* the nearest person (the first one named; scenes where both name one): ``bearing``, ``side``,
  ``distance``, ``walking``, ``facing``, ``crossing``, ``forecast``;
* the first obstacle named (scenes where both name one): ``bearing``, ``side``, ``distance``,
  ``kind``.

Where the nearest person's place is wrong, ``side_errors`` says how: ``mirrored`` (left for
right or right for left), ``another_person`` (the place of a person the annotation names later:
the wrong person named first), ``bearing`` (the band is off: ahead / slight / to the side).

Set beside ``check-visibility --tower`` (what the tower's features carry), it tells whether a fact
is lost in the tower or between the projector and the words. Writes ``--out``: ``facts`` and
``person_place_errors`` per file and pooled over the files.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from socialnav_moe.checks.parse import STATED_KINDS, parse, signature
from socialnav_moe.data.scene_model import MOVES
from socialnav_moe.errors import InputError
from socialnav_moe.io import read_jsonl_lines, write_json

PERSON_KEYS = ("bearing", "side", "distance", "walking", "facing", "crossing", "forecast")
OBSTACLE_KEYS = ("bearing", "side", "distance", "what")


def turn_answers(record: dict, key: str) -> dict[str, str]:
    """Turn kind -> the record's ``key`` text ("answer": the model's, "reference": the annotation)
    of its perception, prediction and reasoning turns."""
    return {t["kind"]: t[key] for t in record.get("turns", []) if t.get("kind") in STATED_KINDS}


def compare(own: dict, ref: dict) -> dict[str, bool]:
    """Fact -> agreement of two parsed descriptions (:func:`.parse.parse`); a nearest-person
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
    if all(ref["free"][m] is not None for m in MOVES):   # the annotation states every move
        out.update({f"room_{m.replace(' ', '_')}": own["free"][m] == ref["free"][m] for m in MOVES})
    if people(own) and people(ref):
        a, b = people(own)[0], people(ref)[0]
        out.update({f"person_{k}": a.get(k) == b.get(k) for k in PERSON_KEYS})
    if obstacles(own) and obstacles(ref):
        a, b = obstacles(own)[0], obstacles(ref)[0]
        out.update({f"obstacle_{'kind' if k == 'what' else k}": a.get(k) == b.get(k)
                    for k in OBSTACLE_KEYS})
    return out


def side_error(own: dict, ref: dict) -> str | None:
    """How the first person's place (bearing, side) of ``own`` differs from ``ref``'s: None when
    it agrees or either names no person, else ``another_person`` / ``mirrored`` / ``bearing``."""
    def place(e):
        return e["bearing"], e["side"]

    po = [e for e in own["entities"] if e["kind"] != "obstacle"]
    pr = [e for e in ref["entities"] if e["kind"] != "obstacle"]
    if not po or not pr or place(po[0]) == place(pr[0]):
        return None
    if any(place(po[0]) == place(e) for e in pr[1:]):
        return "another_person"
    if None not in (po[0]["side"], pr[0]["side"]):
        return "mirrored"
    return "bearing"


def score(records: list[dict]) -> dict:
    """Per fact: the share of records whose own answers agree with the references, and n."""
    hits, seen = Counter(), Counter()
    for own, ref in _parsed(records):
        for fact, ok in compare(own, ref).items():
            seen[fact] += 1
            hits[fact] += ok
    return {f: {"accuracy": round(hits[f] / seen[f], 4), "n": seen[f]} for f in seen}


def place_errors(records: list[dict]) -> dict[str, float]:
    """:func:`side_error`'s kinds as shares of the scenes where both name a person."""
    pairs = [(o, r) for o, r in _parsed(records) if any(e["kind"] != "obstacle" for e in o["entities"])
             and any(e["kind"] != "obstacle" for e in r["entities"])]
    errors = Counter(side_error(o, r) for o, r in pairs)
    return {k: round(errors[k] / len(pairs), 4) if pairs else None
            for k in ("mirrored", "another_person", "bearing")}


def _parsed(records: list[dict]):
    for rec in records:
        yield parse(turn_answers(rec, "answer")), parse(turn_answers(rec, "reference"))


def read_predictions(path: Path) -> list[dict]:
    """The records of a multi-turn evaluation's predictions.jsonl; a bad file is one error line."""
    lines = read_jsonl_lines(path)
    for i, rec in lines:
        if not any(t.get("kind") in STATED_KINDS for t in rec.get("turns", [])):
            raise InputError(path, "no perception/prediction/reasoning turn (a multi-turn "
                             "evaluation's predictions.jsonl is needed)", record=f"line {i}")
    return [rec for _, rec in lines]


def main(args, ctx) -> int:
    files = {p: read_predictions(Path(p)) for p in args.predictions}
    pooled = [r for recs in files.values() for r in recs]
    result = {"files": {p: {"facts": score(recs), "person_place_errors": place_errors(recs)}
                        for p, recs in files.items()},
              "pooled": {"facts": score(pooled), "person_place_errors": place_errors(pooled)}}
    write_json(args.out, result)
    print(f"{'fact':20s} {'own = annotated':>15s} {'n':>5s}   (pooled over {len(files)} file(s))")
    for fact, v in result["pooled"]["facts"].items():
        print(f"{fact:20s} {v['accuracy']:15.3f} {v['n']:5d}")
    print("nearest person's place wrong: " + ", ".join(
        f"{k} {x:.3f}" for k, x in result["pooled"]["person_place_errors"].items() if x is not None))
    print(f"-> {args.out}")
    return 0
