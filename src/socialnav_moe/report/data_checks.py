"""The data checks of the dataset report: does the picture carry each fact the planner reads, and
do the stated answers decide the label (issue 14, item 1)?

The two checks are benchmark commands, not workflow stages (one trains a CNN on 20,000 corpus
images for about 16 minutes): ``benchmarks/visibility.py`` writes ``visibility.json`` and
``benchmarks/stated_facts.py`` writes ``stated_facts.json``, both committed under
``benchmarks/results/``. ``report-data --checks`` turns them into a section of
``tables/dataset_stats.md``: one row per fact or reader, its accuracy, the target and whether
it holds. A file written for another profile is named, not shown (the checks are of the
synthetic set; real SNEI has no scene state to check against).
"""

from __future__ import annotations

from pathlib import Path

from socialnav_moe.errors import InputError
from socialnav_moe.io import read_json

VISIBILITY_TARGET = 0.9     # issue 14: each fact the planner reads, recovered at >= 0.9
STATED_TARGET = 0.95        # issue 14: the stated answers give the action for >= 0.95 of the test scenes


def _get(doc: dict, path: Path, *keys: str):
    cur = doc
    for k in keys:
        if not isinstance(cur, dict) or k not in cur:
            raise InputError(path, f"no {'.'.join(keys)} (not a {path.stem} benchmark result)")
        cur = cur[k]
    return cur


def visibility_rows(doc: dict, path: Path) -> list[tuple[str, float, float, bool]]:
    """(fact, probe accuracy on held-out scenes, majority share, target met) per fact."""
    rows = []
    for name, fact in _get(doc, path, "facts").items():
        acc = float(_get(fact, path, "accuracy"))
        rows.append((name, acc, float(_get(fact, path, "majority")), acc >= VISIBILITY_TARGET))
    return rows


def stated_rows(doc: dict, path: Path) -> list[tuple[str, float, bool | None]]:
    """(reader, exact-action accuracy, target met or None where the target is not its) per reader."""
    rules = float(_get(doc, path, "rules_stated_only", "test", "exact"))
    rows: list[tuple[str, float, bool | None]] = [
        (f"planner's rules on the stated facts, {_get(doc, path, 'sizes', 'test')} test scenes",
         rules, rules >= STATED_TARGET),
        ("same, 265 training scenes", float(_get(doc, path, "rules_stated_only", "train", "exact")), None),
        ("ceiling of any reader of these answers (twin scenes)", float(_get(doc, path, "determinacy", "ceiling")),
         None)]
    for name, label in (("facts_tree", "decision tree on the parsed facts"),
                        ("bow_logreg", "word 1-3-gram logistic regression")):
        rows.append((f"{label}, fitted on 265", float(_get(doc, path, "classifier", "train_265", name, "exact")),
                     None))
    return rows


def _yes(met: bool | None) -> str:
    return "" if met is None else ("yes" if met else "**no**")


def section(paths: list[Path], profile: str) -> list[str]:
    """Markdown lines of the data-checks section for the check files in ``paths``."""
    lines = ["## data checks", ""]
    for path in paths:
        doc = read_json(path)
        if not isinstance(doc, dict):
            raise InputError(path, "not a JSON object")
        kind = "visibility" if "facts" in doc else "stated facts" if "rules_stated_only" in doc else None
        if kind is None:
            raise InputError(path, "neither a visibility.py nor a stated_facts.py result")
        if doc.get("profile") != profile:
            lines += [f"`{path.name}` was written for profile {doc.get('profile')!r}, not {profile!r}; "
                      "not shown.", ""]
            continue
        if kind == "visibility":
            lines += [f"Visibility (`{doc.get('command', path.name)}`): a CNN probe trained on corpus images, "
                      f"scored on held-out scenes; target {VISIBILITY_TARGET}.", "",
                      "| fact | probe accuracy | majority share | target met |", "|---|---|---|---|"]
            lines += [f"| {n} | {a:.3f} | {m:.3f} | {_yes(ok)} |" for n, a, m, ok in visibility_rows(doc, path)]
        else:
            lines += [f"Stated facts decide the label (`{path.name}`): the annotated action recovered from the "
                      f"ground-truth perception, prediction and reasoning answers; target {STATED_TARGET}.", "",
                      "| reader | exact action | target met |", "|---|---|---|"]
            lines += [f"| {n} | {a:.3f} | {_yes(ok)} |" for n, a, ok in stated_rows(doc, path)]
        lines.append("")
    return lines
