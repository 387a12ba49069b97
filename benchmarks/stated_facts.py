"""Do the stated facts decide the label? (issue 14, item 1)

    OMP_NUM_THREADS=1 python benchmarks/stated_facts.py [--profile tiny] [--n-train N] [--n-test N]
        [--big 4000] [--samples 40] [--out benchmarks/results/stated_facts.json]

Generates the profile's synthetic set in a temporary folder (``synth.generate``, no pretraining
corpus) and asks whether the annotated action (``meta.action``) follows from what the answers of
the turns *before* the action turn (perception, prediction, reasoning) state. The action and
explanation answers are never read. Four measurements:

1. ``classifier``: transparent classifiers fitted on the training records, scored on the test
   records: word 1-3-gram counts (single characters kept, so "4" and "m" count) + logistic
   regression (C by 5-fold CV on train) and + a decision tree, and a decision tree on the parsed
   facts (below); exact (direction, speed), direction-only and speed-only accuracy, and the
   majority-class baseline. With ``--big N`` the same classifiers are also fitted on N generated
   training scenes (the same test scenes), which separates "the facts are not stated" from
   "265 scenes are too few".
2. ``rules``: :func:`parse` reads the templated answers back into facts (every person's side,
   distance, facing and motion, groups, obstacles, the free-space sentence, the forecasts, the
   norms of the reasoning turn); :func:`decide` rebuilds a scene from them (each entity at its
   stated bearing and distance, walking speeds from the forecast times, a typical half-width)
   and runs the planner's own decision steps (``planner._lookahead``, ``_speeds``,
   ``_directions``, ``_safe``, ``_direction_score``) on it, with the stated norms and the
   stated free space taking precedence. Because it calls the planner, a change of the planner's
   thresholds reaches it on rerun. Scored on the test scenes and on every generated scene, with
   failures per norm, the cause of each failure (the first decision step where the rebuilt scene
   and the true scene part) and examples that put the stated text next to the quantity the
   planner used. ``rules_stated_only``: the same with only what is stated: every open move gets
   the same room in the planner's score and the 2-s safety check (clearances the dialogue does
   not give) is skipped; the rebuilt geometry only splits a stated side into slight / turn.
3. ``determinacy``: an upper bound for any decider that reads the answers. For each test scene,
   scenes that state *exactly the same facts* are drawn (each entity moved within the region
   where its bearing, rounded distance and forecast stay the same, walking speeds and the
   half-width redrawn, the whole dialogue regenerated and parsed, kept only when the parsed facts
   equal the original's, norms and free space included; a local prior: each thing moves by at
   most 0.9 m in x and y) and labelled by the planner. A scene is *decided* when all its twins
   get its label; ``ceiling`` is the mean share of the most common
   label (the best accuracy of a function of the stated facts under this local prior).
4. ``mirror_matches_planner``: :func:`planner_steps` (the decision steps as ``decide`` runs
   them) on the true scene equals ``planner.analyse``, so the mirror is not stale.

Prints a summary, writes JSON. Deterministic (fixed seeds; OMP_NUM_THREADS=1 advised).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import re
import sys
import tempfile
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))

from socialnav_moe import config  # noqa: E402
from socialnav_moe.data import conversations, planner, snei, synth  # noqa: E402
from socialnav_moe.data.scene_model import (  # noqa: E402
    GROUP_SHAPES,
    MOVES,
    NORMS,
    OBSTACLE_KINDS,
    Obstacle,
    Pedestrian,
    Scene,
)
from socialnav_moe.settings import profile_settings  # noqa: E402

STATED_KINDS = ("perception", "prediction", "reasoning")
STOP = ("stop", "slow")
# Where a bearing word puts a thing (degrees off the heading; mean of each band in the sampler).
BEARING_DEG = {"ahead": 0.0, "slight": 15.6, "side": 30.0}
HALF_WIDTH = {"walkway": (2.0, 3.2), "corridor": (1.8, 2.6)}   # scenes.sample_scene
WALK_SPEED = (0.5, 1.4)                                       # every walker the sampler makes
DEFAULT_SPEED = 1.0
STATED_OPEN_ROOM = 0.45  # (LOOKAHEAD_GAP 0.3 + the room cap 0.6) / 2
NUMBER_WORDS = {w: n for n, w in conversations.NUMBERS.items()}
OBSTACLE_SIZES = {k: v for kinds in OBSTACLE_KINDS.values() for k, v in kinds.items()}


# ============================================================================= parsing
_NUM = r"(\d+(?:\.\d+)?)"
_BEARING_RE = re.compile(r"(directly ahead|slightly to the (left|right)|on the (left|right))"
                         r",\s*(?:about|roughly|around)\s+" + _NUM + r"\s*(?:meters?|m)\b")
_SENT_RE = re.compile(r"(?<=[.!?])\s+")


def _sentences(text: str) -> list[str]:
    return [s.strip() for s in _SENT_RE.split(text.strip()) if s.strip()]


def _where(phrase: str) -> tuple[dict, int] | None:
    """{"bearing", "side", "distance"} of the last bearing+distance in ``phrase``, and its start."""
    hits = list(_BEARING_RE.finditer(phrase))
    if not hits:
        return None
    m = hits[-1]
    if m.group(1) == "directly ahead":
        bearing, side = "ahead", None
    else:
        bearing, side = ("slight", m.group(2)) if m.group(2) else ("side", m.group(3))
    return {"bearing": bearing, "side": side, "distance": float(m.group(4))}, m.start()


def _motion(head: str) -> dict:
    """Walking, facing and crossing from a person's motion words."""
    m = re.search(r"crossing from (left|right) to (left|right)", head)
    if m:
        return {"walking": True, "facing": m.group(2), "crossing": True}
    m = re.search(r"walking to the (left|right)", head)
    if m:
        return {"walking": True, "facing": m.group(1), "crossing": False}
    if re.search(r"walking toward|approaching", head):
        return {"walking": True, "facing": "toward", "crossing": False}
    if re.search(r"walking away|walking ahead", head):
        return {"walking": True, "facing": "away", "crossing": False}
    facing = ("toward" if "facing the robot" in head else "away" if "back to the robot" in head
              else "left" if "facing left" in head else "right" if "facing right" in head
              else None)
    return {"walking": False, "facing": facing, "crossing": False}


def parse_entity(phrase: str) -> dict | None:
    """One noun phrase of the perception answer ("a person walking toward the robot directly
    ahead, about 4 meters away") -> its facts, or None when it names no placed thing."""
    found = _where(phrase)
    if found is None:
        return None
    where, start = found
    head = phrase[:start].strip().lower()
    if re.search(r"group|together|conversation", head):
        n = next((v for w, v in NUMBER_WORDS.items() if re.search(rf"\b{w}\b", head)), None)
        return {"kind": "group", "n": n, **where}
    obstacle = next((k for k in sorted(OBSTACLE_SIZES, key=len, reverse=True)
                     if re.match(rf"(a|an|the)\s+{re.escape(k)}\b", head)), None)
    if obstacle:
        return {"kind": "obstacle", "what": obstacle, **where}
    return {"kind": "person", **_motion(head), **where}


MOVE_WORDS = {"move forward": r"move forward|straight ahead", "slight left": r"slight left",
              "turn left": r"turn left|left turn", "slight right": r"slight right",
              "turn right": r"turn right|right turn"}


def _free_space(sentence: str) -> dict | None:
    """{"left", "ahead", "right"}: True / False, None where the sentence leaves it open.

    A sentence that names moves ("There is room to make a slight left or to turn right.")
    gives one flag per move (MOVES) instead; the current templates name sides only.
    """
    s = sentence.lower()
    if not re.search(r"free space|open space|path ahead is open|enough free space|room to", s):
        return None
    if re.search(r"little free space|no direction", s):
        return {"left": False, "ahead": False, "right": False}
    if re.search(r"slight|turn|room to", s):
        return {m: bool(re.search(pat, s)) for m, pat in MOVE_WORDS.items()}
    sides = {"left": "on the left" in s, "ahead": "ahead" in s, "right": "on the right" in s}
    if sides == {"left": False, "ahead": True, "right": False}:
        # "The path ahead is open." is said both when only ahead and when all three are free
        return {"left": None, "ahead": True, "right": None}
    return sides


def _forecast(sentence: str) -> dict:
    s = sentence.lower()
    m = re.search(r"meet the robot in about " + _NUM, s)
    if m:
        return {"forecast": "meet", "seconds": float(m.group(1))}
    m = re.search(r"cross the robot's path in about " + _NUM, s)
    if m:
        return {"forecast": "cross", "seconds": float(m.group(1))}
    m = re.search(r"walk past the robot on its (left|right)", s)
    if m:
        return {"forecast": "pass", "pass_side": m.group(1)}
    m = re.search(r"further to the (left|right)", s)
    if m:
        return {"forecast": "away_side", "pass_side": m.group(1)}
    if re.search(r"moving away|stay ahead", s):
        return {"forecast": "away"}
    return {"forecast": "stay"}


NORM_PATTERNS = {    # keyword fallback when a sentence is not one of the templates
    "clear_path": r"path ahead is clear|nothing blocks the way",
    "proxemics": r"personal space|proxemics|too close",
    "pass_right": r"pass on the right|keep to the right|oncoming",
    "group_no_cut": r"group",
    "yield_crossing": r"cross|right of way|yield",
    "slow_near_crowd": r"crowd|several people",
    "obstacle_avoid": r"obstacle",
}


def parse_norms(text: str) -> list[str]:
    """The norms the reasoning answer names (template sentences first, then keywords), in
    NORMS order."""
    found = set()
    for sentence in _sentences(text):
        hit = [n for n, options in conversations.NORM_SENTENCES.items() if sentence in options]
        found.update(hit or [n for n, pat in NORM_PATTERNS.items()
                             if re.search(pat, sentence, re.IGNORECASE)])
    return [n for n in NORMS if n in found]


def parse(answers: dict[str, str]) -> dict:
    """The facts stated by the perception, prediction and reasoning answers.

    ``{"setting", "entities": [...nearest first...], "free": {...}, "norms": [...]}``; each
    person / group entity carries the forecast of the prediction answer (matched in order).
    """
    perception = answers.get("perception", "")
    low = perception.lower()
    setting = ("corridor" if re.search(r"corridor|hallway|indoor", low) else
               "walkway" if re.search(r"walkway|footpath|outdoor", low) else None)
    entities, free = [], None
    for sentence in _sentences(perception):
        body = re.sub(r"^i (?:can )?(?:also )?see\s+", "", sentence.rstrip("."), flags=re.I)
        if body != sentence.rstrip("."):
            e = parse_entity(body)
            if e is not None:
                entities.append(e)
                continue
        free = _free_space(sentence) or free
    forecasts = []
    for sentence in _sentences(answers.get("prediction", "")):
        if re.match(r"the (person|group)\b", sentence, re.I):
            forecasts.append(_forecast(sentence))
    movers = [e for e in entities if e["kind"] != "obstacle"]
    for e, f in zip(movers, forecasts):
        e.update(f)
    return {"setting": setting, "entities": entities,
            "free": free or {"left": None, "ahead": None, "right": None},
            "norms": parse_norms(answers.get("reasoning", ""))}


def stated_answers(record: dict) -> dict[str, str]:
    """{kind: answer} of the turns before the action turn (the action and explanation answers
    are left out)."""
    kinds = record["meta"]["turn_kinds"]
    pairs = snei.pairs(record)[:kinds.index("action")]
    return {k: a for k, (_, a) in zip(kinds, pairs) if k in STATED_KINDS}


def signature(facts: dict) -> str:
    """The facts without wording, as one comparable string."""
    return json.dumps(facts, sort_keys=True)


# ============================================================================= the planner's steps
@dataclasses.dataclass
class Steps:
    norms: list[str]
    near: float
    groups_near: bool
    open_: list[bool]
    speeds: list[str]
    speed: str
    directions: list[str]
    safe: list[tuple[str, str]]
    rooms: dict[str, float]
    preferred: tuple[str, str]


def _reconcile(open_: np.ndarray, look, free: dict):
    """Make the rolled-out open moves agree with the stated free space (left / ahead / right,
    or one flag per move). A move the statement opens but the rebuilt scene blocks gets the
    middle of the room an open move has (LOOKAHEAD_GAP .. the score's 0.6 cap)."""
    out = open_.copy()
    if all(m in free for m in MOVES):
        out = np.array([bool(free[m]) for m in MOVES])
    else:
        if free.get("ahead") is not None:
            out[0] = free["ahead"]
        for side in ("left", "right"):
            idx = [MOVES.index(f"slight {side}"), MOVES.index(f"turn {side}")]
            stated = free.get(side)
            if stated is False:
                out[idx] = False
            elif stated is True and not out[idx].any():
                gap = np.minimum(look.people, look.obstacles)
                out[max(idx, key=lambda i: gap[i])] = True
    opened = out & ~open_
    if opened.any():
        people, obstacles = look.people.copy(), look.obstacles.copy()
        people[opened] = np.maximum(people[opened], STATED_OPEN_ROOM)
        obstacles[opened] = np.maximum(obstacles[opened], STATED_OPEN_ROOM)
        look = look._replace(people=people, obstacles=obstacles)
    return out, look


def planner_steps(scene: Scene, norms: list[str] | None = None, free: dict | None = None,
                  geometry: bool = True) -> Steps:
    """``planner.analyse``, step by step; ``norms`` / ``free`` replace what the scene gives.

    ``geometry=False`` (the stated-only decider) keeps of the scene's geometry only what the
    statement leaves open (which move of a stated side is open, the nearest distance): every
    open move gets the same room (STATED_OPEN_ROOM) in the planner's score, and the 2-s
    safety check is skipped (the dialogue states no clearances).
    """
    look, open_ = planner._lookahead(scene)
    if norms is None:
        norms = planner._norms(scene, look, open_)
    if free is not None:
        open_, look = _reconcile(open_, look, free)
    if not geometry:
        same = np.full(len(MOVES), STATED_OPEN_ROOM)
        look = look._replace(people=same, obstacles=same)
    crossing = "yield_crossing" in norms
    speeds, speed = planner._speeds(scene, crossing, "slow_near_crowd" in norms,
                                    norms != ["clear_path"])
    directions = planner._directions(open_, norms)
    candidates = [(d, s) for d in directions for s in speeds]
    safe = planner._safe(scene, candidates) if geometry else candidates
    moves = list(dict.fromkeys(d for d, _ in safe))
    rooms = {d: round(float(planner._direction_score(d, look, MOVES.index(d))), 3)
             for d in MOVES}
    if crossing or not moves:
        preferred = STOP
    else:
        best = max(moves, key=lambda d: planner._direction_score(d, look, MOVES.index(d)))
        preferred = (best, speed) if (best, speed) in safe else next(a for a in safe
                                                                     if a[0] == best)
    near = min((p.distance for p in scene.pedestrians if p.y > 0), default=math.inf)
    groups_near = any(m.distance < 2.5 for ms in scene.groups().values() for m in ms)
    return Steps(list(norms), near, groups_near, [bool(v) for v in open_], speeds, speed,
                 directions, safe, rooms, tuple(preferred))


def speed_breakpoints(step: float = 0.01) -> dict[str, list[float]]:
    """Distances where ``planner._speeds`` changes its answer (one standing person straight
    ahead), with and without caution: the thresholds as the planner has them now."""
    out = {}
    for caution in (False, True):
        last, points = None, []
        for d in np.arange(1.0, 8.0, step):
            s = Scene("walkway", 3.0, "day", pedestrians=(Pedestrian(0.0, float(d), "away"),))
            got = planner._speeds(s, False, False, caution)
            if last is not None and got != last:
                points.append(round(float(d), 2))
            last = got
        out["caution" if caution else "no_caution"] = points
    return out


# ============================================================================= rules: rebuild + decide
def _solve(f, target: float, lo: float = 0.3, hi: float = 12.0) -> float:
    """r in [lo, hi] with f(r) ~= target (f increasing), by bisection."""
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if f(mid) < target else (lo, mid)
    return (lo + hi) / 2


def _angle(e: dict) -> float:
    sign = 1.0 if e.get("side") == "right" else -1.0
    return math.radians(sign * BEARING_DEG[e["bearing"]])


def _stated_distance(e: dict) -> float:
    """The middle of the distance band a stated distance stands for (1 m: 1.2-1.5 m)."""
    d = e["distance"]
    return 1.35 if d <= 1 else d


def rebuild(facts: dict) -> Scene:
    """A scene that states ``facts``: each thing at its stated bearing and distance."""
    people, obstacles, gid = [], [], 0
    for e in facts["entities"]:
        a, d = _angle(e), _stated_distance(e)
        if e["kind"] == "person":
            x, y = d * math.sin(a), max(d * math.cos(a), 1.2)
            speed = 0.0
            if e["walking"]:
                speed = DEFAULT_SPEED
                if e.get("forecast") == "meet":
                    speed = y / max(e["seconds"], 0.5) - 0.9
                elif e.get("forecast") == "cross":
                    speed = abs(x) / max(e["seconds"], 0.5)
                speed = float(np.clip(speed, *WALK_SPEED))
            people.append(Pedestrian(round(x, 2), round(y, 2), e["facing"] or "toward",
                                     round(speed, 2)))
        elif e["kind"] == "group":
            shape = GROUP_SHAPES[e.get("n") == 3]
            my = np.mean([dy for _, dy, _ in shape])
            rel = [(dx, dy - my, f) for dx, dy, f in shape]

            def nearest(r, a=a, rel=rel):
                return min(math.hypot(r * math.sin(a) + dx, r * math.cos(a) + dy)
                           for dx, dy, _ in rel)
            r = _solve(nearest, d)
            cx, cy = r * math.sin(a), r * math.cos(a)
            people += [Pedestrian(round(cx + dx, 2), round(cy + dy, 2), f, 0.0, gid)
                       for dx, dy, f in rel]
            gid += 1
        else:
            w, dep, h = OBSTACLE_SIZES[e["what"]]

            def dist(r, a=a, dep=dep):
                return math.hypot(r * math.sin(a), max(r * math.cos(a) - dep / 2, 0.1))
            r = _solve(dist, d)
            obstacles.append(Obstacle(e["what"], round(r * math.sin(a), 2),
                                      round(r * math.cos(a), 2), w, dep, h))
    setting = facts["setting"] or "walkway"
    lo, hi = HALF_WIDTH[setting]
    need = max([abs(p.x) + 0.3 for p in people] + [abs(o.x) + o.width / 2 + 0.05
                                                    for o in obstacles], default=0.0)
    return Scene(setting, round(max((lo + hi) / 2, need), 2), "day", 0.0, tuple(people),
                 tuple(obstacles))


def decide(facts: dict, geometry: bool = True) -> tuple[tuple[str, str], Steps, Scene]:
    """The planner's decision on the scene rebuilt from the stated facts (``geometry=False``:
    with no clearance the statement does not give, :func:`planner_steps`)."""
    scene = rebuild(facts)
    steps = planner_steps(scene, facts["norms"], facts["free"], geometry)
    return steps.preferred, steps, scene


# ============================================================================= failure causes
def _fmt_m(d: float) -> str:
    return "none" if not math.isfinite(d) else f"{d:.2f} m"


def cause(true: Steps, guess: Steps) -> str:
    """The first decision step where the guessed (rebuilt or twin) scene parts from the true one."""
    t, g = true.preferred, guess.preferred
    if true.norms != guess.norms:
        return "norms differ"
    if (t == STOP) != (g == STOP):
        if true.open_ != guess.open_:
            return "stop vs move: open moves differ"
        return "stop vs move: 2-s safety check"
    if t[0] != g[0]:
        if true.open_[0] != guess.open_[0]:
            return "direction: whether ahead is open"
        if true.open_ != guess.open_:
            return "direction: which side move is open (slight vs turn)"
        if sorted({d for d, _ in true.safe}) != sorted({d for d, _ in guess.safe}):
            return "direction: 2-s safety check"
        return "direction: room score (clearances not stated)"
    if true.speed != guess.speed:
        if true.groups_near != guess.groups_near:
            return "speed: group within 2.5 m"
        return "speed: nearest distance vs thresholds"
    return "speed: preferred speed unsafe, fallback"


def _near_phrase(answers: dict, scene: Scene) -> str:
    """The perception phrase of the nearest person (or group member)."""
    text = answers.get("perception", "")
    for sentence in _sentences(text):
        e = parse_entity(re.sub(r"^i (?:can )?(?:also )?see\s+", "", sentence.rstrip("."),
                                flags=re.I))
        if e and e["kind"] in ("person", "group"):
            return sentence
    return "(no person stated)"


def explain(rid: str, answers: dict, norms: list[str], label, got, why: str, true: Steps,
            guess: Steps, scene: Scene, other: str = "the stated facts give") -> dict:
    """One failure: the stated text next to the scene quantity the planner used (``other``:
    what the guessed steps are, in the text)."""
    free_sentence = next((s for s in _sentences(answers.get("perception", ""))
                          if _free_space(s) is not None), "")
    if why.startswith("speed"):
        stated = _near_phrase(answers, scene)
        used = (f"nearest person {_fmt_m(true.near)} (group member within 2.5 m: "
                f"{true.groups_near}) -> speeds {true.speeds}, preferred {true.speed}; the "
                f"stated distance gives {guess.speeds}, preferred {guess.speed}")
        if why.endswith("fallback"):
            used = (f"preferred ({label[0]}, {true.speed}) fails the 2-s check; safe: "
                    f"{true.safe}")
    elif why.startswith("direction") or why.startswith("stop"):
        stated = free_sentence
        opened = [d for d, ok in zip(MOVES, true.open_) if ok]
        g_opened = [d for d, ok in zip(MOVES, guess.open_) if ok]
        used = (f"open moves {opened} ({other} {g_opened}); safe {true.safe}; "
                f"scores {{{', '.join(f'{d}: {true.rooms[d]}' for d in opened)}}}; "
                f"half-width {scene.half_width} m")
    else:
        stated = answers.get("reasoning", "")
        used = f"norms {true.norms}"
    return {"id": rid, "norms": norms, "label": list(label), "rules": list(got), "cause": why,
            "stated": stated, "planner_used": used}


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


def classifier_check(train: list[dict], test: list[dict]) -> dict:
    """Bag-of-words (1-3 grams) LR and tree, a tree on parsed facts, the majority class."""
    from sklearn.feature_extraction import DictVectorizer
    from sklearn.feature_extraction.text import CountVectorizer
    from sklearn.linear_model import LogisticRegression
    from sklearn.model_selection import GridSearchCV, KFold
    from sklearn.tree import DecisionTreeClassifier

    def text(r):
        return " ".join(stated_answers(r).values())

    ytr = ["|".join(_label(r)) for r in train]
    gold = [_label(r) for r in test]
    out = {}

    def score(pred):
        return _scores([tuple(p.split("|")) for p in pred], gold)

    major = Counter(ytr).most_common(1)[0][0]
    out["majority"] = {"label": major.split("|"), **score([major] * len(test))}
    vec = CountVectorizer(ngram_range=(1, 3), token_pattern=r"(?u)\b\w+\b", lowercase=True)
    xtr, xte = vec.fit_transform(map(text, train)), vec.transform(map(text, test))
    if len(set(ytr)) > 1:
        cv = KFold(min(5, len(train)), shuffle=True, random_state=0)
        lr = GridSearchCV(LogisticRegression(max_iter=5000), {"C": [0.1, 1.0, 10.0]}, cv=cv,
                          error_score=0.0).fit(xtr, ytr)
        out["bow_logreg"] = {"C": lr.best_params_["C"], **score(lr.predict(xte))}
    else:
        out["bow_logreg"] = {"C": None, **score([major] * len(test))}
    tree = DecisionTreeClassifier(random_state=0).fit(xtr, ytr)
    out["bow_tree"] = {"leaves": int(tree.get_n_leaves()), **score(tree.predict(xte))}
    dv = DictVectorizer(sparse=False)
    ftr = dv.fit_transform([fact_features(parse(stated_answers(r))) for r in train])
    fte = dv.transform([fact_features(parse(stated_answers(r))) for r in test])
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


# ============================================================================= determinacy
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
    entities = conversations._entities(scene)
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


# ============================================================================= driver
def generate_records(data, n_train: int, n_test: int) -> tuple[list[dict], list[dict]]:
    data = dataclasses.replace(data, n_train=n_train, n_test=n_test)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "data"
        synth.generate(data, out, None, workers=1)
        return (snei.read_records(out / "train.jsonl"), snei.read_records(out / "test.jsonl"))


def run(profile: str = "tiny", n_train: int | None = None, n_test: int | None = None,
        big: int | None = None, samples: int = 40, config_file: str | Path = ROOT / "config.yaml",
        ) -> dict:
    t0 = time.perf_counter()
    cfg = config.load(config_file)
    data = profile_settings(cfg, profile).data
    if not hasattr(data, "n_train"):
        raise SystemExit(f"profile {profile!r} has no synthetic data set")
    n_train = data.n_train if n_train is None else n_train
    n_test = data.n_test if n_test is None else n_test
    train, test = generate_records(data, n_train, n_test)
    seconds = {"generate": round(time.perf_counter() - t0, 2)}
    result = {"profile": profile, "seed": data.seed, "annotator": data.annotator,
              "sizes": {"train": len(train), "test": len(test)},
              "stated_turns": list(STATED_KINDS),
              "planner_speed_breakpoints_m": speed_breakpoints(),
              "label_counts_test": dict(Counter("|".join(_label(r)) for r in test).most_common())}
    t = time.perf_counter()
    result["classifier"] = {f"train_{len(train)}": classifier_check(train, test)}
    seconds["classifier"] = round(time.perf_counter() - t, 2)
    t = time.perf_counter()
    result["rules"] = {"test": rules_check(test), "train": rules_check(train)}
    result["rules_stated_only"] = {"test": rules_check(test, geometry=False),
                                   "train": rules_check(train, geometry=False)}
    seconds["rules"] = round(time.perf_counter() - t, 2)
    if big:
        t = time.perf_counter()
        # Scene i depends on (seed, i) only: indices n_train..n_train+n_test are the test scenes.
        extra = max(big - n_train, 0)
        all_train, _ = generate_records(data, n_train + n_test + extra, 0)
        same = all_train[n_train:n_train + n_test]
        assert [r["conversations"] for r in same] == [r["conversations"] for r in test], \
            "big set does not reproduce the test scenes"
        big_train = all_train[:n_train] + all_train[n_train + n_test:]
        result["sizes"]["big_train"] = len(big_train)
        result["classifier"][f"train_{len(big_train)}"] = classifier_check(big_train, test)
        result["rules"]["big_train"] = rules_check(big_train)
        result["rules_stated_only"]["big_train"] = rules_check(big_train, geometry=False)
        seconds["big"] = round(time.perf_counter() - t, 2)
    if samples > 0:
        t = time.perf_counter()
        result["determinacy"] = determinacy_check(test, samples)
        seconds["determinacy"] = round(time.perf_counter() - t, 2)
    seconds["total"] = round(time.perf_counter() - t0, 2)
    result["seconds"] = seconds
    return result


def summary(res: dict) -> str:
    lines = [f"stated facts -> action, profile {res['profile']} "
             f"(train {res['sizes']['train']}, test {res['sizes']['test']}"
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
    lines.append(f"  seconds {res['seconds']}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="tiny")
    ap.add_argument("--config", default=str(ROOT / "config.yaml"))
    ap.add_argument("--n-train", type=int, default=None)
    ap.add_argument("--n-test", type=int, default=None)
    ap.add_argument("--big", type=int, nargs="?", const=4000, default=None,
                    help="also fit the classifiers on this many training scenes (default 4000)")
    ap.add_argument("--samples", type=int, default=40,
                    help="twins per test scene in the determinacy check (0: skip)")
    ap.add_argument("--out", default=str(ROOT / "benchmarks/results/stated_facts.json"))
    args = ap.parse_args(argv)
    res = run(args.profile, args.n_train, args.n_test, args.big, args.samples, args.config)
    print(summary(res))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
