"""Reading what the report needs from the results tree (:mod:`socialnav_moe.plan` lists the
files).

Per recipe and seed (``config.run_dir``): ``metrics.json`` (every table) and
``predictions.jsonl`` (the figures, for the final recipe and its no-RFT counterpart). The test
set ``results/<p>/data/original/test.jsonl`` (annotated and acceptable actions) and the dataset
report (``<out>/figures/dataset_examples.png``, ``augmentations.png``,
``<out>/tables/dataset_stats.md``). Optional, used when present: ``rft.json`` beside the RFT
model, the SFT-only / RFT-only / alignment-only ``metrics.json`` of the final recipe, baseline
metrics given on the command line, and the MLflow store (training curves).
"""

from __future__ import annotations

import dataclasses
import functools
from importlib import resources
from pathlib import Path
from typing import Iterable, Mapping

import yaml

from socialnav_moe import config, io
from socialnav_moe.config import Recipe
from socialnav_moe.errors import InputError
from socialnav_moe.plan import METRICS, PREDICTIONS, Study, stage_metric_paths, test_file


@functools.lru_cache(maxsize=1)
def paper_results() -> dict:
    """The paper's reported numbers and claims (``paper_results.yaml``)."""
    text = resources.files("socialnav_moe").joinpath("paper_results.yaml").read_text(encoding="utf-8")
    return yaml.safe_load(text)


MISSING = "missing input of the report (run the stage that writes it first)"


def check_exists(paths: Iterable[Path]) -> None:
    """Raise one InputError naming the first missing file."""
    for p in paths:
        if not Path(p).is_file():
            raise InputError(p, MISSING)


def read_json(path: str | Path) -> dict:
    obj = io.read_json(path, missing=MISSING)
    if not isinstance(obj, dict):
        raise InputError(path, "expected a JSON object")
    return obj


def read_jsonl(path: str | Path) -> list[dict]:
    return io.read_jsonl(path, missing=MISSING)


def load_runs(study: Study, recipes: Iterable[Recipe]) -> dict[Recipe, list[dict]]:
    """``metrics.json`` of every recipe, one dict per seed it runs with (``recipe_seeds``, in
    the config's seed order)."""
    return {r: [read_json(study.run(r, s) / METRICS) for s in study.recipe_seeds(r)]
            for r in dict.fromkeys(recipes)}


def table_runs(study: Study, table: str, runs: Mapping[Recipe, list[dict]]) -> dict[Recipe, list[dict]]:
    """The per-seed metrics of ``runs`` restricted to one table's seeds (a recipe that another
    table runs with more seeds shows, in this table, the seeds its neighbours have)."""
    keep = set(study.seeds_of(table))
    return {r: [m for s, m in zip(study.recipe_seeds(r), per_seed) if s in keep]
            for r, per_seed in runs.items() if r in study.tables[table]}


def scene_scores(study: Study, runs: Mapping[Recipe, list[dict]]):
    """``values(recipe, metric) -> {seed: {scene id: value}}``: a run's per-scene ``sms`` or
    ``action`` (1 / 0 / None) from its metrics.json ``per_record`` (``runs``: the per-seed
    metrics :func:`load_runs` read), for paired comparisons; None when a seed's metrics.json has
    none (written before per-scene scores existed) or the recipe was not loaded."""
    def values(recipe: Recipe, metric: str) -> dict[int, dict[str, float | None]] | None:
        per_seed = {m.get("seed") if m.get("seed") is not None else s: m.get("per_record")
                    for s, m in zip(study.recipe_seeds(recipe), runs.get(recipe, ()))}
        if not per_seed or any(p is None for p in per_seed.values()):
            return None
        return {s: dict(zip(p["id"], p[metric])) for s, p in per_seed.items()}

    return values


def stage_scores(study: Study, label: str):
    """``values(metric) -> {seed: {scene id: value}}`` of one of the final recipe's stage rows
    (:func:`stage_metrics`; e.g. its SFT-only models), None where it has no per-scene scores."""
    rows = stage_metrics(study).get(label, [])

    def values(metric: str) -> dict[int, dict[str, float | None]] | None:
        if not rows or any(r.get("per_record") is None for r in rows):
            return None
        return {r.get("seed", i): dict(zip(r["per_record"]["id"], r["per_record"][metric])) for i, r in enumerate(rows)}

    return values


def load_predictions(study: Study, recipe: Recipe) -> dict[int, list[dict]]:
    return {s: read_jsonl(study.run(recipe, s) / PREDICTIONS) for s in study.recipe_seeds(recipe)}


def load_test(profile: str) -> dict[str, dict]:
    """Test records by id (their ``meta`` holds the annotated and acceptable actions)."""
    return {rec["id"]: rec for rec in read_jsonl(test_file(profile))}


def optional_json(path: Path) -> dict | None:
    return read_json(path) if path.is_file() else None


def rft_summaries(study: Study, recipe: Recipe) -> dict[int, dict]:
    """``rft.json`` (reward before and after RFT) per seed, where it exists."""
    if recipe.rft == "none":
        return {}
    found = {s: optional_json(study.run(recipe, s).parent / "rft.json") for s in study.recipe_seeds(recipe)}
    return {s: d for s, d in found.items() if d is not None}


def stage_metrics(study: Study) -> dict[str, list[dict]]:
    """Metrics of the final recipe's earlier stages, and of its models fed blank images (does it
    use the image?), where the evaluation wrote them (:func:`stage_metric_paths`)."""
    found = {}
    for label, paths in stage_metric_paths(study).items():
        rows = [read_json(p) for p in paths if p.is_file()]
        if rows:
            found[label] = rows
    return found


@dataclasses.dataclass
class Baseline:
    """An outside model's evaluation (e.g. GPT-4o through the API): metrics and predictions."""

    label: str
    metrics: list[dict]
    predictions: list[dict]


def parse_baseline(spec: str, study: Study) -> Baseline:
    """``LABEL=PATH`` where PATH is a ``metrics.json`` (``{seed}``, ``{profile}`` expand); a
    ``predictions.jsonl`` beside the first one is read too."""
    label, sep, template = spec.partition("=")
    if not sep or not label or not template:
        raise InputError("--baseline", f"expected LABEL=PATH, got {spec!r}")
    paths = [Path(template.format(seed=s, profile=study.profile)) for s in study.seeds]
    paths = list(dict.fromkeys(paths))
    metrics = [read_json(p) for p in paths]
    preds_file = paths[0].with_name(PREDICTIONS)
    preds = read_jsonl(preds_file) if preds_file.is_file() else []
    return Baseline(label, metrics, preds)


def discover_baselines(profile: str, known: Iterable[str] = ()) -> list[Baseline]:
    """``results/<p>/baselines/<name>/metrics.json`` (and predictions.jsonl beside it), one per
    outside model; ``<name>`` matching a name in ``known`` case-insensitively takes that name."""
    names = {k.lower(): k for k in known}
    found = []
    for path in sorted((config.results_root(profile) / "baselines").glob(f"*/{METRICS}")):
        label = names.get(path.parent.name.lower(), path.parent.name)
        preds = path.with_name(PREDICTIONS)
        found.append(Baseline(label, [read_json(path)], read_jsonl(preds) if preds.is_file() else []))
    return found
