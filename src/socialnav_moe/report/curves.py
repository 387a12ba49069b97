"""Training curves of one recipe from the MLflow store: one panel per stage and metric.

Each stage shows its training loss, except GRPO/GSPO, whose loss is noise by construction (an
advantage-weighted ratio near 1): it shows the mean reward per step and the KL to the
reference policy instead (TRL's ``reward`` and ``kl`` logs). DPO shows its loss.

Runs are found by their tags (``tracking.run``): rule ``align`` with recipe ``<slm>-<vision>``,
``sft`` with ``<backbone>/<sft setting>``, ``rft`` with ``.../<rft>`` and ``moeft`` with the
whole recipe slug, each with its seed; the latest finished run of each (rule, recipe, seed)
wins. Any failure to read the store gives no curves and the reason, never an error: the
curves are an illustration, not a result.
"""

from __future__ import annotations

from typing import Iterable

from socialnav_moe import shipped
from socialnav_moe.config import Recipe

Curves = dict[str, dict[str, list[tuple[int, float]]]]


def stage_tags(recipe: Recipe) -> list[tuple[str, str]]:
    """(rule, recipe tag) of each training stage of ``recipe``, upstream first."""
    stages = [("align", recipe.backbone), ("sft", recipe.sft_tag)]
    if recipe.rft != "none":
        stages.append(("rft", recipe.rft_tag))
    return stages + [("moeft", recipe.slug)]


def panels(recipe: Recipe) -> list[tuple[str, str, str, str]]:
    """``(panel, rule, recipe tag, metric)`` of each curve of ``recipe``, upstream first."""
    out = []
    for rule, tag in stage_tags(recipe):
        metrics = ("reward", "kl") if rule == "rft" and recipe.rft_method in ("grpo", "gspo") else ("loss",)
        out += [(f"{rule} {m}", rule, tag, m) for m in metrics]
    return out


def _quote(value: str) -> str:
    return "'" + value.replace("'", "\\'") + "'"


def read_curves(profile: str, recipe: Recipe, seeds: Iterable[int],
                uri: str | None = None) -> tuple[Curves, str]:
    """``({panel: {seed: [(step, value)]}}, note)`` (panels of :func:`panels`); the note says
    what was missing."""
    try:
        from mlflow.tracking import MlflowClient

        from socialnav_moe import tracking

        client = MlflowClient(tracking_uri=uri or tracking.tracking_uri())
        exp = client.get_experiment_by_name(tracking.experiment_name(profile))
        if exp is None:
            return {}, f"no MLflow experiment {tracking.experiment_name(profile)}"
        wanted = {str(s) for s in seeds}
        curves: Curves = {}
        for panel, rule, tag, metric in panels(recipe):
            runs = client.search_runs(
                [exp.experiment_id],
                filter_string=f"tags.rule = {_quote(rule)} and tags.recipe = {_quote(tag)}",
                order_by=["attributes.start_time DESC"], max_results=200)
            per_seed: dict[str, list[tuple[int, float]]] = {}
            for run in runs:
                seed = run.data.tags.get("seed", "0")
                if run.info.status != "FINISHED" or seed in per_seed:
                    continue
                if rule != "align" and seed not in wanted:
                    continue
                history = client.get_metric_history(run.info.run_id, metric)
                per_seed[seed] = [(int(m.step), float(m.value)) for m in sorted(history, key=lambda m: m.step)]
            curves[panel] = per_seed
    except Exception as exc:  # noqa: BLE001 - the store is optional input
        return {}, f"cannot read the MLflow store ({type(exc).__name__}: {str(exc).splitlines()[0][:120]})"
    missing = [rule for rule, c in curves.items() if not c]
    note = ("no runs for " + ", ".join(missing)) if missing else ""
    if "align loss" in missing and _shipped_step_i(profile, recipe):
        note += f" ({shipped.folder(profile)}/ ships this Step I: a copied one has no training curve here)"
    return curves, note


def _shipped_step_i(profile: str, recipe: Recipe) -> bool:
    manifest = shipped.load_manifest(shipped.folder(profile))
    return manifest is not None and f"{recipe.backbone}/align/model" in manifest["artifacts"]
