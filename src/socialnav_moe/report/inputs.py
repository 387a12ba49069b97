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
from typing import Iterable, Mapping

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


@dataclasses.dataclass(frozen=True)
class Study:
    """What the report reads of the config, resolved once: the profile, its seeds, the final
    recipe, each table's recipes (``config.table_recipes``) and seeds (``table_seeds``: the
    first N of the profile's), and where a run lives."""

    cfg: dict
    profile: str
    seeds: tuple[int, ...]
    final: Recipe
    tables: dict[str, list[Recipe]]
    table_seeds: dict[str, tuple[int, ...]] = dataclasses.field(default_factory=dict)
    pretrains_lm: bool = False      # smoke/tiny: the language models are pretrained here (probe-lm)

    @classmethod
    def of(cls, cfg: dict, profile: str) -> "Study":
        from socialnav_moe.settings import profile_settings

        ps, tables = profile_settings(cfg, profile), config.table_recipes(cfg)
        return cls(cfg, profile, ps.seeds, config.final_recipe(cfg), tables,
                   {t: ps.seeds_for(t) for t in tables}, ps.pretrain_lm is not None)

    def seeds_of(self, table: str) -> tuple[int, ...]:
        """The seeds of one table's recipes."""
        return self.table_seeds.get(table, self.seeds)

    def recipe_seeds(self, recipe: Recipe) -> tuple[int, ...]:
        """The seeds a recipe runs with: every seed of every table that lists it (the final
        recipe: all the profile's seeds), in the profile's order."""
        wanted = set(self.seeds) if recipe == self.final else set()
        for table, recipes in self.tables.items():
            if recipe in recipes:
                wanted |= set(self.seeds_of(table))
        return tuple(s for s in self.seeds if s in wanted)

    def run(self, recipe: Recipe, seed: int) -> Path:
        """The final stage's folder of ``recipe`` and ``seed`` (``config.run_dir``)."""
        return config.run_dir(self.profile, recipe, seed)


def no_rft(recipe: Recipe) -> Recipe:
    """The same recipe without reinforcement fine-tuning."""
    return dataclasses.replace(recipe, rft="none")


def figure_recipes(study: Study) -> list[Recipe]:
    """The recipes the figures read predictions of: the final one and its no-RFT counterpart."""
    return list(dict.fromkeys([study.final, no_rft(study.final)]))


def figure_names(final: Recipe) -> list[str]:
    """The figures the full report draws (``figures/<name>.png``) for the ``final`` recipe: the
    RFT figure only when it has RFT."""
    names = ["claims", "outputs", "rft", "failures", "routing", "training_curves"]
    return names if final.rft != "none" else [n for n in names if n != "rft"]


def selected_tables(study: Study, tables: Iterable[str] | None) -> list[str]:
    """Table keys to build (``claims`` stands for every table); all of them by default."""
    known = list(study.tables)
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


def required_inputs(study: Study, out: str | Path, tables: Iterable[str] | None = None) -> list[Path]:
    """Every file the report needs (``tables`` given: only those tables' metrics). A table's
    recipe is read with every seed it runs with (:func:`load_runs`: ``recipe_seeds``), not only
    the table's own: the final recipe in an ablation table waits for all its seeds."""
    paths = [study.run(r, s) / METRICS for t in selected_tables(study, tables) for r in study.tables[t]
             for s in study.recipe_seeds(r)]
    if not tables:
        paths += [study.run(r, s) / f for r in figure_recipes(study)
                  for s in study.recipe_seeds(r) for f in (METRICS, PREDICTIONS)]
        paths.append(test_file(study.profile))
        paths += [Path(out) / f for f in (*DATASET_FIGURES, DATASET_TABLE)]
        if study.pretrains_lm:
            paths.append(lm_probe_file(study))
    return list(dict.fromkeys(paths))


def lm_probe_file(study: Study) -> Path:
    """``probe-lm``'s JSON for the final recipe's pretrained language model (smoke/tiny)."""
    return config.results_root(study.profile) / study.final.slm / "pretrain_lm_probe.json"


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


# The report's rows of the final recipe's earlier stages and of its models fed blank images; the
# learning table, the stage effects and the summary find them by these names.
STEP_I_ONLY = "Step I only (alignment)"
SFT_ONLY = "SFT only (no RFT, no MoE)"
BLANK_IMAGES_ROW = "SocialNav-MoE fed blank images"

# The tables that list the final recipe's earlier stages, its blank-image models and outside models
# beside their recipes; the claims read them too.
STAGE_ROW_TABLES = ("table1_efficiency", "table2_accuracy")


def stage_metric_paths(study: Study, *, optional: bool = True) -> dict[str, list[Path]]:
    """Where the evaluation writes the metrics of the final recipe's earlier stages and of its
    models fed blank images, per report row (the workflow builds these; with ``optional``, also
    the RFT-only row, which it does not build)."""
    final = study.final
    runs = [study.run(final, s) for s in study.seeds]
    paths = {
        STEP_I_ONLY: [config.results_root(study.profile) / final.backbone / "align" / METRICS],
        SFT_ONLY: [d.parent.parent / METRICS for d in runs],
        BLANK_IMAGES_ROW: [d / config.BLANK_IMAGES / METRICS for d in runs],
    }
    if optional and final.rft != "none":
        paths[f"SFT + {final.rft} (no MoE)"] = [d.parent / METRICS for d in runs]
    return {label: list(dict.fromkeys(p)) for label, p in paths.items()}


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
