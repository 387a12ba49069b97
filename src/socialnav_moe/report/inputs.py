"""What the report reads from the results tree, and the list of files it needs.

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
from typing import Iterable

import yaml

from socialnav_moe import config, io
from socialnav_moe.config import Recipe
from socialnav_moe.errors import InputError

METRICS = "metrics.json"
PREDICTIONS = "predictions.jsonl"
DATASET_FIGURES = ("figures/dataset_examples.png", "figures/augmentations.png")
DATASET_TABLE = "tables/dataset_stats.md"
CLAIMS = "claims"


@functools.lru_cache(maxsize=1)
def paper_results() -> dict:
    """The paper's reported numbers and claims (``paper_results.yaml``)."""
    text = resources.files("socialnav_moe").joinpath("paper_results.yaml").read_text(encoding="utf-8")
    return yaml.safe_load(text)


def seeds(cfg: dict, profile: str) -> list[int]:
    from socialnav_moe.settings import profile_settings

    return list(profile_settings(cfg, profile).seeds)


def no_rft(recipe: Recipe) -> Recipe:
    """The same recipe without reinforcement fine-tuning."""
    return dataclasses.replace(recipe, rft="none")


def figure_recipes(cfg: dict) -> list[Recipe]:
    """The recipes the figures read predictions of: the final one and its no-RFT counterpart."""
    final = config.final_recipe(cfg)
    return list(dict.fromkeys([final, no_rft(final)]))


def figure_names(cfg: dict) -> list[str]:
    """The figures the full report draws (``figures/<name>.png``): the RFT figure only when the
    final recipe has RFT."""
    names = ["outputs", "rft", "failures", "routing", "training_curves"]
    return names if config.final_recipe(cfg).rft != "none" else [n for n in names if n != "rft"]


def selected_tables(cfg: dict, tables: Iterable[str] | None) -> list[str]:
    """Table keys to build (``claims`` stands for every table); all of them by default."""
    known = list(config.table_recipes(cfg))
    if not tables:
        return known
    chosen: list[str] = []
    for t in tables:
        if t == CLAIMS:
            chosen += known
        elif t in known:
            chosen.append(t)
        else:
            raise InputError("--tables", f"unknown table {t!r}; choose from {known + [CLAIMS]}")
    return list(dict.fromkeys(chosen))


def required_inputs(cfg: dict, profile: str, out: str | Path,
                    tables: Iterable[str] | None = None) -> list[Path]:
    """Every file the report needs (``tables`` given: only those tables' metrics)."""
    recipes = config.table_recipes(cfg)
    runs = [r for t in selected_tables(cfg, tables) for r in recipes[t]]
    paths = [config.run_dir(profile, r, s) / METRICS for r in runs for s in seeds(cfg, profile)]
    if not tables:
        paths += [config.run_dir(profile, r, s) / f for r in figure_recipes(cfg)
                  for s in seeds(cfg, profile) for f in (METRICS, PREDICTIONS)]
        paths.append(test_file(profile))
        paths += [Path(out) / f for f in (*DATASET_FIGURES, DATASET_TABLE)]
    return list(dict.fromkeys(paths))


MISSING = "missing input of the report (run the stage that writes it first)"


def check_exists(paths: Iterable[Path]) -> None:
    """Raise one InputError naming the first missing file."""
    for p in paths:
        if not Path(p).is_file():
            raise InputError(p, MISSING)


def test_file(profile: str) -> Path:
    return config.data_dir(profile, "original") / "test.jsonl"


def images_dir(profile: str) -> Path:
    return config.data_dir(profile, "original") / "images"


def read_json(path: str | Path) -> dict:
    obj = io.read_json(path, missing=MISSING)
    if not isinstance(obj, dict):
        raise InputError(path, "expected a JSON object")
    return obj


def read_jsonl(path: str | Path) -> list[dict]:
    return io.read_jsonl(path, missing=MISSING)


def load_runs(cfg: dict, profile: str, recipes: Iterable[Recipe]) -> dict[Recipe, list[dict]]:
    """``metrics.json`` of every recipe, one dict per seed (in the config's seed order)."""
    return {r: [read_json(config.run_dir(profile, r, s) / METRICS) for s in seeds(cfg, profile)]
            for r in dict.fromkeys(recipes)}


def load_predictions(cfg: dict, profile: str, recipe: Recipe) -> dict[int, list[dict]]:
    return {s: read_jsonl(config.run_dir(profile, recipe, s) / PREDICTIONS) for s in seeds(cfg, profile)}


def load_test(profile: str) -> dict[str, dict]:
    """Test records by id (their ``meta`` holds the annotated and acceptable actions)."""
    return {rec["id"]: rec for rec in read_jsonl(test_file(profile))}


def optional_json(path: Path) -> dict | None:
    return read_json(path) if path.is_file() else None


def rft_summaries(cfg: dict, profile: str, recipe: Recipe) -> dict[int, dict]:
    """``rft.json`` (reward before and after RFT) per seed, where it exists."""
    if recipe.rft == "none":
        return {}
    found = {s: optional_json(config.run_dir(profile, recipe, s).parent / "rft.json")
             for s in seeds(cfg, profile)}
    return {s: d for s, d in found.items() if d is not None}


# The tables that list the final recipe's earlier stages, its blank-image models and outside models
# beside their recipes; the claims read them too.
STAGE_ROW_TABLES = ("table1_efficiency", "table2_accuracy")


def stage_metric_paths(cfg: dict, profile: str, *, optional: bool = True) -> dict[str, list[Path]]:
    """Where the evaluation writes the metrics of the final recipe's earlier stages and of its
    models fed blank images, per report row (the workflow builds these; with ``optional``, also
    the RFT-only row, which it does not build)."""
    final = config.final_recipe(cfg)
    runs = [config.run_dir(profile, final, s) for s in seeds(cfg, profile)]
    paths = {
        "Step I only (alignment)": [config.results_root(profile) / final.backbone / "align" / METRICS],
        "SFT only (no RFT, no MoE)": [d.parent.parent / METRICS for d in runs],
        "SocialNav-MoE fed blank images": [d / config.BLANK_IMAGES / METRICS for d in runs],
    }
    if optional and final.rft != "none":
        paths[f"SFT + {final.rft} (no MoE)"] = [d.parent / METRICS for d in runs]
    return {label: list(dict.fromkeys(p)) for label, p in paths.items()}


def stage_metrics(cfg: dict, profile: str) -> dict[str, list[dict]]:
    """Metrics of the final recipe's earlier stages, and of its models fed blank images (does it
    use the image?), where the evaluation wrote them (:func:`stage_metric_paths`)."""
    found = {}
    for label, paths in stage_metric_paths(cfg, profile).items():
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


def parse_baseline(spec: str, cfg: dict, profile: str) -> Baseline:
    """``LABEL=PATH`` where PATH is a ``metrics.json`` (``{seed}``, ``{profile}`` expand); a
    ``predictions.jsonl`` beside the first one is read too."""
    label, sep, template = spec.partition("=")
    if not sep or not label or not template:
        raise InputError("--baseline", f"expected LABEL=PATH, got {spec!r}")
    paths = [Path(template.format(seed=s, profile=profile)) for s in seeds(cfg, profile)]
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
