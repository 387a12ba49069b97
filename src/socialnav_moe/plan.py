"""The DAG's plan, as the config asks for it: the profile's seeds, the final recipe, each table's
recipes and the seeds each runs with (:class:`Study`), and the files a report reads (a table's
metrics, the figures' predictions, the final recipe's earlier stages). The workflow builds its
targets from it and the report reads the same files, so neither decides alone what a table
needs (:mod:`socialnav_moe.report.inputs` reads them).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Iterable

from socialnav_moe import config
from socialnav_moe.config import Recipe
from socialnav_moe.errors import InputError
from socialnav_moe.settings import profile_settings

METRICS = "metrics.json"
PREDICTIONS = "predictions.jsonl"
DATASET_FIGURES = ("figures/dataset_examples.png", "figures/augmentations.png")
DATASET_TABLE = "tables/dataset_stats.md"
CLAIMS = "claims"
# The report's own tables beside the paper's (report.effects builds them).
LEARNING_TABLE, RFT_EFFECT_TABLE = "learning", "rft_effect"


@dataclasses.dataclass(frozen=True)
class Study:
    """What the report reads of the config, resolved once: the profile, its seeds, the final
    recipe, each table's recipes (``config.table_recipes``) and seeds (``table_seeds``: the
    first N of the profile's), and where a run lives."""

    profile: str
    seeds: tuple[int, ...]
    final: Recipe
    tables: dict[str, list[Recipe]]
    recipes: list[Recipe]           # every recipe of the tables, once (config.all_recipes)
    table_seeds: dict[str, tuple[int, ...]] = dataclasses.field(default_factory=dict)
    pretrains_lm: bool = False      # smoke/tiny: the language models are pretrained here (probe-lm)

    @classmethod
    def of(cls, cfg: dict, profile: str) -> "Study":
        ps, tables = profile_settings(cfg, profile), config.table_recipes(cfg)
        return cls(profile, ps.seeds, config.final_recipe(cfg), tables, config.all_recipes(cfg),
                   {t: ps.seeds_for(t) for t in tables}, ps.pretrain_lm is not None)

    def seeds_of(self, table: str) -> tuple[int, ...]:
        """The seeds of one table's recipes."""
        return self.table_seeds.get(table, self.seeds)

    def recipe_seeds(self, recipe: Recipe) -> tuple[int, ...]:
        """The seeds a recipe runs with: every seed of every table that lists it (the final
        recipe: all the profile's seeds; its no-RFT sibling, the RFT figure's other arm: at least
        the first), in the profile's order."""
        wanted = set(self.seeds) if recipe == self.final else set()
        if recipe == no_rft(self.final):       # the RFT figure's other arm, where no table lists it
            wanted.add(self.seeds[0])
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


def test_file(profile: str) -> Path:
    return config.data_dir(profile, "original") / "test.jsonl"


def images_dir(profile: str) -> Path:
    return config.data_dir(profile, "original") / "images"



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




def own_table_keys(recipes: Iterable[Recipe]) -> list[str]:
    """The tables of our own the report writes for these recipes (the RFT table only where a
    recipe has RFT)."""
    return [LEARNING_TABLE] + ([RFT_EFFECT_TABLE] if any(r.rft != "none" for r in recipes) else [])
