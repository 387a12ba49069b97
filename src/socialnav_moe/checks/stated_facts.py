"""``check-stated-facts``: do the stated facts decide the label?

    python -m socialnav_moe check-stated-facts --out results/tiny/checks/stated_facts.json
        [--n-train N] [--n-val N] [--big 4000] [--samples 40]

Generates the profile's synthetic set in a temporary folder (``synth.generate``, no pretraining
corpus) and asks whether the annotated action (``meta.action``) follows from what the answers of
the turns *before* the action turn (perception, prediction, reasoning) state. The action and
explanation answers are never read. Four measurements:

1. ``classifier``: transparent classifiers fitted on the training records, scored on the
   validation records (the test scenes are the report's): word 1-3-gram counts (single
   characters kept, so "4" and "m" count) + logistic regression (C by 5-fold CV on train) and +
   a decision tree, and a decision tree on the parsed facts (below); exact (direction, speed),
   direction-only and speed-only accuracy, and the majority-class baseline. With ``--big N``
   the same classifiers are also fitted on N generated training scenes (the same validation
   scenes), which separates "the facts are not stated" from "265 scenes are too few".
2. ``rules``: ``parse.parse`` reads the templated answers back into facts (every person's
   side, distance, facing and motion, groups, obstacles, the free-space sentence, the forecasts,
   the norms of the reasoning turn); ``decide.decide`` rebuilds a scene from them (each
   entity at its stated bearing and distance, walking speeds from the forecast times, a typical
   half-width) and runs the planner's own decision (``planner.lookahead`` and ``planner.decide``)
   on it, with the stated norms and the
   stated free space taking precedence. Because it calls the planner, a change of the planner's
   thresholds reaches it on rerun. Scored on the validation scenes and on every generated scene, with
   failures per norm, the cause of each failure (the first decision step where the rebuilt scene
   and the true scene part) and examples that put the stated text next to the quantity the
   planner used. ``rules_stated_only``: the same with only what is stated: every open move gets
   the same room in the planner's score and the 2-s safety check (clearances the dialogue does
   not give) is skipped; the rebuilt geometry only splits a stated side into slight / turn.
3. ``determinacy``: an upper bound for any decider that reads the answers. For each validation scene,
   scenes that state *exactly the same facts* are drawn (each entity moved within the region
   where its bearing, rounded distance and forecast stay the same, walking speeds and the
   half-width redrawn, the whole dialogue regenerated and parsed, kept only when the parsed facts
   equal the original's, norms and free space included; a local prior: each thing moves by at
   most 0.9 m in x and y) and labelled by the planner. A scene is *decided* when all its twins
   get its label; ``ceiling`` is the mean share of the most common
   label (the best accuracy of a function of the stated facts under this local prior).
4. ``mirror_matches_planner``: ``decide.planner_steps`` (the decision as ``decide`` runs it)
   on the true scene equals ``planner.analyse``.

Prints a summary, writes JSON. Deterministic (fixed seeds). This module holds the classifier
and rules checks and the driver; :mod:`.parse` reads the answers back into facts,
:mod:`.decide` rebuilds the scene and runs the planner on it, :mod:`.twins` is the
determinacy check.
"""

from __future__ import annotations

import dataclasses
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

from socialnav_moe.checks.decide import cause, decide, explain, planner_steps, speed_breakpoints
from socialnav_moe.checks.parse import OBSTACLE_SIZES, STATED_KINDS, parse, stated_answers
from socialnav_moe.checks.twins import determinacy_check
from socialnav_moe.data import planner, snei, synth
from socialnav_moe.data.scene_model import Scene
from socialnav_moe.errors import InputError
from socialnav_moe.io import write_json
from socialnav_moe.settings import CheckSettings


# ============================================================================= checks
def _label(rec: dict) -> tuple[str, str]:
    a = rec["meta"]["action"]
    return a["direction"], a["speed"]


def _scores(pred: list, gold: list) -> dict:
    n = max(len(gold), 1)
    return {"exact": round(sum(p == g for p, g in zip(pred, gold)) / n, 4),
            "direction": round(sum(p[0] == g[0] for p, g in zip(pred, gold)) / n, 4),
            "speed": round(sum(p[1] == g[1] for p, g in zip(pred, gold)) / n, 4)}


def fact_features(facts: dict) -> dict[str, float]:
    """The parsed facts as a flat feature dict (for a tree on the parsed answers)."""
    f: dict[str, float] = {f"norm={n}": 1.0 for n in facts["norms"]}
    for k, v in facts["free"].items():
        f[f"free_{k}"] = {True: 1.0, False: 0.0, None: 0.5}[v]
    f["corridor"] = float(facts["setting"] == "corridor")
    sign = {"left": -1.0, "right": 1.0, None: 0.0}
    level = {"ahead": 0.0, "slight": 1.0, "side": 2.0}
    for kind in ("person", "group", "obstacle"):
        ents = [e for e in facts["entities"] if e["kind"] == kind]
        f[f"n_{kind}"] = float(len(ents))
        if ents:
            e = ents[0]
            f[f"{kind}_distance"] = e["distance"]
            f[f"{kind}_bearing"] = sign[e["side"]] * level[e["bearing"]]
            if kind == "obstacle":
                f["obstacle_width"] = OBSTACLE_SIZES[e["what"]][0]
    toward = [e for e in facts["entities"] if e["kind"] == "person" and e["facing"] == "toward"
              and e["walking"]]
    if toward:
        e = toward[0]
        f["oncoming_distance"] = e["distance"]
        f["oncoming_bearing"] = sign[e["side"]] * level[e["bearing"]]
        f["oncoming_meet_s"] = e.get("seconds", 0.0)
    ahead = [e for e in facts["entities"] if e["kind"] != "obstacle" and e["bearing"] == "ahead"]
    f["nearest_ahead_distance"] = min((e["distance"] for e in ahead), default=9.0)
    f["nearest_distance"] = min((e["distance"] for e in facts["entities"]
                                 if e["kind"] != "obstacle"), default=9.0)
    return f


def classifier_check(train: list[dict], held: list[dict]) -> dict:
    """Bag-of-words (1-3 grams) LR and tree, a tree on parsed facts, the majority class."""
    from sklearn.feature_extraction import DictVectorizer
    from sklearn.feature_extraction.text import CountVectorizer
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import GridSearchCV, KFold
    from sklearn.tree import DecisionTreeClassifier

    def text(r):
        return " ".join(stated_answers(r).values())

    ytr = ["|".join(_label(r)) for r in train]
    gold = [_label(r) for r in held]
    out = {}

    def score(pred):
        return _scores([tuple(p.split("|")) for p in pred], gold)

    major = Counter(ytr).most_common(1)[0][0]
    out["majority"] = {"label": major.split("|"), **score([major] * len(held))}
    vec = CountVectorizer(ngram_range=(1, 3), token_pattern=r"(?u)\b\w+\b", lowercase=True)
    xtr, xte = vec.fit_transform(map(text, train)), vec.transform(map(text, held))
    if len(set(ytr)) > 1:
        cv = KFold(min(5, len(train)), shuffle=True, random_state=0)
        lr = GridSearchCV(LogisticRegression(max_iter=5000), {"C": [0.1, 1.0, 10.0]}, cv=cv,
                          error_score=0.0).fit(xtr, ytr)
        out["bow_logreg"] = {"C": lr.best_params_["C"], **score(lr.predict(xte))}
    else:
        out["bow_logreg"] = {"C": None, **score([major] * len(held))}
    tree = DecisionTreeClassifier(random_state=0).fit(xtr, ytr)
    out["bow_tree"] = {"leaves": int(tree.get_n_leaves()), **score(tree.predict(xte))}
    dv = DictVectorizer(sparse=False)
    ftr = dv.fit_transform([fact_features(parse(stated_answers(r))) for r in train])
    fte = dv.transform([fact_features(parse(stated_answers(r))) for r in held])
    ftree = DecisionTreeClassifier(random_state=0, min_samples_leaf=2).fit(ftr, ytr)
    out["facts_tree"] = {"leaves": int(ftree.get_n_leaves()), **score(ftree.predict(fte))}
    out["n_features_bow"] = int(xtr.shape[1])
    return out


def rules_check(records: list[dict], n_examples: int = 5, geometry: bool = True) -> dict:
    """The rule-based parser + the planner's steps, on ``records``."""
    pred, gold = [], []
    per_norm: dict[str, Counter] = defaultdict(Counter)
    causes: Counter = Counter()
    examples, mirror_ok, parsed_norms_ok = [], 0, 0
    for r in records:
        answers = stated_answers(r)
        facts = parse(answers)
        got, guess, _ = decide(facts, geometry)
        scene = Scene.from_dict(r["meta"]["scene"])
        true = planner_steps(scene)
        label = _label(r)
        mirror_ok += true.preferred == tuple(planner.analyse(scene).preferred)
        parsed_norms_ok += facts["norms"] == r["meta"]["norms"]
        pred.append(got)
        gold.append(label)
        ok = got == label
        for n in r["meta"]["norms"]:
            per_norm[n]["n"] += 1
            per_norm[n]["failures"] += not ok
        if not ok:
            why = cause(true, guess) if true.preferred == label else "label is not the planner's"
            causes[why] += 1
            if len(examples) < n_examples:
                examples.append(explain(r["id"], answers, r["meta"]["norms"], label, got, why,
                                        true, guess, scene))
    n = max(len(records), 1)
    return {"n": len(records), **_scores(pred, gold),
            "norms_parsed_exactly": round(parsed_norms_ok / n, 4),
            "mirror_matches_planner": round(mirror_ok / n, 4),
            "per_norm": {k: dict(v) for k, v in sorted(per_norm.items())},
            "causes": dict(causes.most_common()), "examples": examples}



# ============================================================================= driver
def generate_records(data, n_train: int, n_val: int) -> tuple[list[dict], list[dict]]:
    """The profile's first ``n_train`` training and ``n_val`` validation records (no test scene)."""
    data = dataclasses.replace(data, n_train=n_train, n_test=0, n_val=n_val)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "data"
        synth.generate(data, out, None, workers=1)
        return (snei.read_records(out / "train.jsonl"), (snei.read_records(out / "val.jsonl") if n_val else []))


def run(data, profile: str, n_train: int | None = None, n_val: int | None = None,
        big: int | None = None, samples: int = 40) -> tuple[dict, dict]:
    """Every check on the synthetic set of ``data`` (a profile's ``SyntheticData``): the result
    and the seconds each part took."""
    t0 = time.perf_counter()
    n_train = data.n_train if n_train is None else n_train
    n_val = data.n_val if n_val is None else n_val
    train, val = generate_records(data, n_train, n_val)
    seconds = {"generate": round(time.perf_counter() - t0, 2)}
    result = {"profile": profile, "seed": data.seed, "annotator": data.annotator,
              "sizes": {"train": len(train), "val": len(val)},
              "stated_turns": list(STATED_KINDS),
              "planner_speed_breakpoints_m": speed_breakpoints(),
              "label_counts_val": dict(Counter("|".join(_label(r)) for r in val).most_common())}
    t = time.perf_counter()
    result["classifier"] = {f"train_{len(train)}": classifier_check(train, val)}
    seconds["classifier"] = round(time.perf_counter() - t, 2)
    t = time.perf_counter()
    result["rules"] = {"val": rules_check(val), "train": rules_check(train)}
    result["rules_stated_only"] = {"val": rules_check(val, geometry=False),
                                   "train": rules_check(train, geometry=False)}
    seconds["rules"] = round(time.perf_counter() - t, 2)
    if big:
        t = time.perf_counter()
        # Scene i depends on (seed, i) only: the first n_train of them are the training scenes.
        big_train, _ = generate_records(data, max(big, n_train), 0)
        result["sizes"]["big_train"] = len(big_train)
        result["classifier"][f"train_{len(big_train)}"] = classifier_check(big_train, val)
        result["rules"]["big_train"] = rules_check(big_train)
        result["rules_stated_only"]["big_train"] = rules_check(big_train, geometry=False)
        seconds["big"] = round(time.perf_counter() - t, 2)
    if samples > 0:
        t = time.perf_counter()
        result["determinacy"] = determinacy_check(val, samples)
        seconds["determinacy"] = round(time.perf_counter() - t, 2)
    seconds["total"] = round(time.perf_counter() - t0, 2)
    return result, seconds


def summary(res: dict) -> str:
    lines = [f"stated facts -> action, profile {res['profile']} "
             f"(train {res['sizes']['train']}, val {res['sizes']['val']}"
             + (f", big train {res['sizes']['big_train']}" if "big_train" in res["sizes"] else "")
             + f"); planner speed breakpoints {res['planner_speed_breakpoints_m']}"]
    for size, block in res["classifier"].items():
        for name in ("majority", "bow_logreg", "bow_tree", "facts_tree"):
            b = block[name]
            lines.append(f"  classifier {size:>11} {name:<11} exact {b['exact']:.3f}  "
                         f"direction {b['direction']:.3f}  speed {b['speed']:.3f}")
    for name, split, b in [(k, sp, b) for k in ("rules", "rules_stated_only")
                           for sp, b in res[k].items()]:
        lines.append(f"  {name:<17} {split:>9} (n={b['n']:>4})  exact {b['exact']:.3f}  "
                     f"direction {b['direction']:.3f}  speed {b['speed']:.3f}  "
                     f"(norms parsed {b['norms_parsed_exactly']:.3f}, mirror "
                     f"{b['mirror_matches_planner']:.3f})")
        lines.append(f"             causes: {b['causes']}")
    d = res.get("determinacy")
    if d:
        lines.append(f"  determinacy (n={d['n']}, {d['twins_found_mean']} twins/scene): "
                     f"decided {d['decided_fraction']:.3f}  agreement {d['mean_agreement']:.3f}"
                     f"  ceiling {d['ceiling']:.3f}")
        lines.append(f"             causes: {d['causes']}")
    return "\n".join(lines)


def main(args, ctx) -> int:
    settings = ctx.settings
    if not settings.synthetic:
        raise InputError(ctx.config_file, f"profile {ctx.profile!r} has no synthetic data set "
                         "(the check needs the scene state behind each record)",
                         record=f"profiles.{ctx.profile}.data")
    samples = (settings.checks or CheckSettings()).twin_samples if args.samples is None else args.samples
    res, seconds = run(settings.data, ctx.profile, args.n_train, args.n_val, args.big, samples)
    print(summary(res) + f"\n  seconds {seconds} (not in the JSON: a rebuild writes the same bytes)")
    write_json(args.out, res)
    print(f"wrote {args.out}")
    return 0
