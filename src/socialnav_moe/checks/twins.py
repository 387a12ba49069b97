"""The determinacy check of the stated-facts check (:mod:`.stated_facts`): do scenes that state the same facts get the
same label?

:func:`twins` draws scenes whose parsed stated facts equal a scene's (each thing moved within
the region where its stated facts stay the same); :func:`determinacy_check` labels them with the
planner and counts how often all twins agree.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter, defaultdict

import numpy as np

from socialnav_moe.checks.decide import HALF_WIDTH, WALK_SPEED, cause, explain, planner_steps
from socialnav_moe.checks.parse import parse, signature, stated_answers
from socialnav_moe.data import conversations, planner
from socialnav_moe.data.scene_model import Obstacle, Pedestrian, Scene


def _entity_scene(setting: str, hw: float, kind: str, thing) -> Scene:
    if kind == "obstacle":
        return Scene(setting, hw, "day", obstacles=(thing,))
    return Scene(setting, hw, "day", pedestrians=tuple(thing) if kind == "group" else (thing,))


def _entity_facts(scene: Scene, rng) -> dict:
    answers = {"perception": conversations.perception(scene, rng),
               "prediction": conversations.prediction(scene, rng)}
    return parse(answers)["entities"][0]


def _facts_of(scene: Scene, rng) -> tuple[dict, tuple[str, str]]:
    a = planner.analyse(scene)
    answers = {"perception": conversations.perception(scene, rng),
               "prediction": conversations.prediction(scene, rng),
               "reasoning": conversations.reasoning(a.norms, rng)}
    return parse(answers), tuple(a.preferred)


def _moved(kind: str, thing, dx: float, dy: float, rng):
    if kind == "person":
        speed = round(float(rng.uniform(*WALK_SPEED)), 2) if thing.walking else 0.0
        return dataclasses.replace(thing, x=round(thing.x + dx, 2), y=round(thing.y + dy, 2),
                                   speed=speed)
    if kind == "group":
        return [dataclasses.replace(m, x=round(m.x + dx, 2), y=round(m.y + dy, 2)) for m in thing]
    return dataclasses.replace(thing, x=round(thing.x + dx, 2), y=round(thing.y + dy, 2))


def _fits(people: list[Pedestrian], obstacles: list[Obstacle], hw: float) -> bool:
    if any(abs(p.x) > hw - 0.3 or p.y < 1.0 for p in people):
        return False
    if any(abs(o.x) + o.width / 2 > hw or o.y - o.depth / 2 < 0.4 for o in obstacles):
        return False
    for i, p in enumerate(people):
        if any(math.hypot(p.x - q.x, p.y - q.y) < 0.5 for q in people[i + 1:]):
            return False
        for o in obstacles:
            if (max(abs(p.x - o.x) - o.width / 2, 0) ** 2
                    + max(abs(p.y - o.y) - o.depth / 2, 0) ** 2) < 0.25 ** 2:
                return False
    return True


def twins(scene: Scene, rng: np.random.Generator, want: int, tries: int = 400,
          local_tries: int = 40, box: float = 0.9) -> list[tuple[Scene, tuple[str, str]]]:
    """Up to ``want`` other scenes whose parsed stated facts equal ``scene``'s, with labels."""
    target, _ = _facts_of(scene, rng)
    key = signature(target)
    entities = conversations.entities(scene)
    found = []
    for _ in range(tries):
        lo, hi = HALF_WIDTH[scene.setting]
        hw = round(float(rng.uniform(lo, hi)), 2)
        people, obstacles, ok = [], [], True
        for (_, kind, thing), want_e in zip(entities, target["entities"]):
            for _ in range(local_tries):
                dx, dy = rng.uniform(-box, box, size=2)
                moved = _moved(kind, thing, float(dx), float(dy), rng)
                if _entity_facts(_entity_scene(scene.setting, 9.0, kind, moved), rng) == want_e:
                    break
            else:
                ok = False
                break
            if kind == "obstacle":
                obstacles.append(moved)
            else:
                people += moved if kind == "group" else [moved]
        if not ok or not _fits(people, obstacles, hw):
            continue
        cand = dataclasses.replace(scene, half_width=hw, pedestrians=tuple(people),
                                   obstacles=tuple(obstacles))
        facts, label = _facts_of(cand, rng)
        if signature(facts) == key:
            found.append((cand, label))
            if len(found) >= want:
                break
    return found


def determinacy_check(records: list[dict], samples: int, seed: int = 0,
                      n_examples: int = 5) -> dict:
    """How often scenes that state the same facts get the same label."""
    rng = np.random.default_rng(seed)
    decided, agree, ceiling, counts = 0, [], [], []
    per_norm: dict[str, Counter] = defaultdict(Counter)
    causes: Counter = Counter()
    examples = []
    for r in records:
        scene = Scene.from_dict(r["meta"]["scene"])
        label = tuple(planner.analyse(scene).preferred)
        found = twins(scene, rng, samples)
        labels = [label] + [lab for _, lab in found]
        counts.append(len(found))
        same = sum(lab == label for lab in labels) / len(labels)
        agree.append(same)
        ceiling.append(Counter(labels).most_common(1)[0][1] / len(labels))
        is_decided = same == 1.0
        decided += is_decided
        for n in r["meta"]["norms"]:
            per_norm[n]["n"] += 1
            per_norm[n]["undecided"] += not is_decided
        if not is_decided:
            other, olab = next((c, lab) for c, lab in found if lab != label)
            true, twin = planner_steps(scene), planner_steps(other)
            why = cause(true, twin)
            causes[why] += 1
            if len(examples) < n_examples:
                answers = stated_answers(r)
                ex = explain(r["id"], answers, r["meta"]["norms"], label, olab, why, true, twin,
                             scene, "a twin stating the same has")
                ex["twin_label"] = ex.pop("rules")
                ex["twin_scene"] = other.to_dict()
                ex["share_same"] = round(same, 3)
                examples.append(ex)
    n = max(len(records), 1)
    return {"n": len(records), "samples_per_scene": samples,
            "twins_found_mean": round(float(np.mean(counts)) if counts else 0.0, 2),
            "scenes_without_twins": int(sum(c == 0 for c in counts)),
            "decided_fraction": round(decided / n, 4),
            "mean_agreement": round(float(np.mean(agree)) if agree else 0.0, 4),
            "ceiling": round(float(np.mean(ceiling)) if ceiling else 0.0, 4),
            "per_norm": {k: dict(v) for k, v in sorted(per_norm.items())},
            "causes": dict(causes.most_common()), "examples": examples}
