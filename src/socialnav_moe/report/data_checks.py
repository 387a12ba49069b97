"""The data checks of the dataset report: does the picture carry each fact the planner reads,
and do the stated answers decide the label?

The checks are DAG rules of their own (``check-visibility`` and ``check-stated-facts``,
``workflow/rules/checks.smk``; :mod:`socialnav_moe.checks`); ``report-data --checks`` turns
their JSON files into a section of ``tables/dataset_stats.md``: one row per fact or reader and
its accuracy beside the baseline it has to beat. A file written for another profile is named,
not shown.
"""

from __future__ import annotations

from pathlib import Path

from socialnav_moe.errors import InputError
from socialnav_moe.io import read_json


def _get(doc: dict, path: Path, *keys: str):
    cur = doc
    for k in keys:
        if not isinstance(cur, dict) or k not in cur:
            raise InputError(path, f"no {'.'.join(keys)} (not a {path.stem} check result)")
        cur = cur[k]
    return cur


def visibility_rows(doc: dict, path: Path) -> list[tuple[str, float, float, bool]]:
    """(fact, probe accuracy on held-out scenes, majority share, beats the majority) per fact."""
    return [(name, float(_get(fact, path, "accuracy")), float(_get(fact, path, "majority")),
             bool(_get(fact, path, "beats_majority")))
            for name, fact in _get(doc, path, "facts").items()]


def stated_rows(doc: dict, path: Path) -> list[tuple[str, float]]:
    """(reader, exact-action accuracy) per reader of the stated answers."""
    sizes = _get(doc, path, "sizes")
    train = f"train_{_get(sizes, path, 'train')}"
    rows = [(f"planner's rules on the stated facts, {_get(sizes, path, 'val')} validation scenes",
             float(_get(doc, path, "rules_stated_only", "val", "exact"))),
            (f"same, {_get(sizes, path, 'train')} training scenes",
             float(_get(doc, path, "rules_stated_only", "train", "exact")))]
    if "determinacy" in doc:
        rows.append(("ceiling of any reader of these answers (twin scenes)",
                     float(_get(doc, path, "determinacy", "ceiling"))))
    for name, label in (("facts_tree", "decision tree on the parsed facts"),
                        ("bow_logreg", "word 1-3-gram logistic regression"),
                        ("majority", "the most frequent action")):
        rows.append((f"{label}, fitted on {_get(sizes, path, 'train')}",
                     float(_get(doc, path, "classifier", train, name, "exact"))))
    return rows


def section(paths: list[Path], profile: str) -> list[str]:
    """Markdown lines of the data-checks section for the check files in ``paths``."""
    lines = ["## data checks", ""]
    for path in paths:
        doc = read_json(path)
        if not isinstance(doc, dict):
            raise InputError(path, "not a JSON object")
        kind = "visibility" if "facts" in doc else "stated facts" if "rules_stated_only" in doc else None
        if kind is None:
            raise InputError(path, "neither a check-visibility nor a check-stated-facts result")
        if doc.get("profile") != profile:
            lines += [f"`{path.name}` was written for profile {doc.get('profile')!r}, not {profile!r}; "
                      "not shown.", ""]
            continue
        if kind == "visibility":
            lines += [f"Visibility (`check-visibility`, {doc.get('probe', 'a probe')}): each fact the planner "
                      "reads, probed from the pixels and scored on held-out scenes. A fact is read when the "
                      "probe's error is at most half the majority class's.", "",
                      "| fact | probe accuracy | majority share | read |", "|---|---|---|---|"]
            lines += [f"| {n} | {a:.3f} | {m:.3f} | {'yes' if ok else '**no**'} |"
                      for n, a, m, ok in visibility_rows(doc, path)]
        else:
            lines += ["Stated facts decide the label (`check-stated-facts`): the annotated action recovered "
                      "from the ground-truth perception, prediction and reasoning answers.", "",
                      "| reader | exact action |", "|---|---|"]
            lines += [f"| {n} | {a:.3f} |" for n, a in stated_rows(doc, path)]
        lines.append("")
    return lines
