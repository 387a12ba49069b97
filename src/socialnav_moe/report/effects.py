"""Two tables of our own beside the paper's nine: what the models learn, and what RFT changes.

* ``learning``: the final recipe's action accuracy after each stage, with its *own* earlier
  answers (the paper's multi-turn inference) and with the *ground-truth* ones (teacher forcing:
  what the model does with a correct description), beside the linear probe on its pretrained
  tower's features and the pretrained language model alone (text, the annotated earlier answers:
  ``probe-lm``), the constant answer and the same models fed blank images; and how often its
  own description states the scene's open moves exactly (does it read the picture?).
* ``rft_effect``: per RFT recipe of the config, the mean reward on held-out prompts (the test
  split's action turns) before and after RFT, under the run's own reward (DPO: SSR) and under the
  hard reward of eq. 6 (exact match: the action), and the share of GRPO/GSPO groups whose rewards
  differ (a group without spread has zero advantage, eq. 4). From each run's ``rft.json``.

Both are :class:`~socialnav_moe.report.tables.Table` objects, written like the paper's tables.
"""

from __future__ import annotations

from socialnav_moe import config, plan
from socialnav_moe.plan import Study
from socialnav_moe.report import inputs
from socialnav_moe.report.tables import (
    OURS,
    Label,
    Metric,
    Row,
    Table,
    TableSpec,
    bold_cells,
    columns_for,
    rft_name,
    summarize_metric,
)

LEARNING = TableSpec(plan.LEARNING_TABLE, "L", (Label("Model", "model"),), (), (
    Metric("action_accuracy", "Action acc. (own history)"),
    Metric("truth_history_action_accuracy", "Action acc. (ground-truth history)"),
    Metric("probe_action_accuracy", "Action acc. (linear probe on the tower)"),
    Metric("perception_free_space_accuracy", "Free space stated right (own description)"),
    Metric("direction_accuracy", "Direction acc. (own history)"),
    Metric("sms", "SMS")))
RFT_EFFECT = TableSpec(plan.RFT_EFFECT_TABLE, "R", (Label("RFT", "rft", rft_name),), (), (
    Metric("own_before", "Own reward before", better=None),
    Metric("own_after", "Own reward after"),
    Metric("hard_before", "Hard reward before", better=None),
    Metric("hard_after", "Hard reward after"),
    Metric("spread", "Groups with reward spread", better=None)))


def _table(spec: TableSpec, rows: list[Row], caption: str, n_seeds: int) -> Table:
    columns = columns_for(spec, rows)
    return Table(spec, caption, columns, rows, bold_cells(columns, rows), n_seeds)


def _row(spec: TableSpec, label: str, runs: list[dict], recipe=None) -> Row:
    return Row([label], {}, {m.key: summarize_metric(runs, m) for m in spec.metrics},
               {"model": label}, recipe)


def probe_metrics(study: Study) -> dict | None:
    """``probe.json`` of the final recipe's pretrained tower (smoke/tiny), None elsewhere."""
    path = config.results_root(study.profile) / study.final.vision / "pretrain_vision" / "probe.json"
    return inputs.optional_json(path)


FINAL_ROW, CONSTANT_ROW = f"{OURS} (final recipe)", "Constant answer (training majority)"


def learning_table(study: Study, runs: dict, stages: dict[str, list[dict]]) -> Table:
    """Rows: the constant answer and the tower's probe (where pretrained here), then the final
    recipe's stages (``inputs.stage_metrics``) and the final recipe itself."""
    rows = []
    probe = probe_metrics(study)
    if probe is not None:
        rows.append(_row(LEARNING, CONSTANT_ROW,
                         [{"action_accuracy": probe["constant_answer_accuracy"]}]))
        rows.append(_row(LEARNING, f"Linear probe on the pretrained {study.final.vision} tower",
                         [{"probe_action_accuracy": probe["probe_action_accuracy"]}]))
    lm = inputs.optional_json(plan.lm_probe_file(study)) if study.pretrains_lm else None
    if lm is not None:
        rows.append(_row(LEARNING, f"Pretrained {study.final.slm} language model alone (text)",
                         [{"truth_history_action_accuracy": lm["action_accuracy"]}]))
    blank = [k for k in stages if k == plan.BLANK_IMAGES_ROW]
    for label in [k for k in stages if k not in blank]:
        rows.append(_row(LEARNING, label, stages[label]))
    rows.append(_row(LEARNING, FINAL_ROW, runs.get(study.final, []), study.final))
    for label in blank:
        rows.append(_row(LEARNING, label, stages[label]))
    caption = (f"What the models learn (profile {study.profile}, final recipe {study.final.slug}): exact-action "
               "accuracy on the test split with the model's own earlier answers (the paper's multi-turn "
               "inference) and with the annotated ones; the linear probe predicts the action from the frozen "
               "tower's pooled features (fitted on the training images); the language model alone answers from the "
               "annotated earlier answers without the image (probe-lm); free space stated right: the share of "
               "the model's own scene descriptions that name exactly the scene's open moves; mean ± 95% t-interval over "
               f"{len(study.seeds)} seed(s).")
    return _table(LEARNING, rows, caption, len(study.seeds))


def rft_values(summary: dict) -> dict:
    """One ``rft.json`` as the table's cells: greedy rewards before/after on the held-out prompts."""
    own = summary.get("reward") or "ssr"
    before, after = summary["reward_before"]["greedy"], summary["reward_after"]["greedy"]
    return {"own_before": before.get(own), "own_after": after.get(own), "hard_before": before.get("hard"),
            "hard_after": after.get("hard"), "spread": summary.get("groups_with_reward_spread")}


def rft_recipes(study: Study) -> list:
    """The config's RFT recipes that end in the final MoE (table order, each once)."""
    seen = [r for rows in study.tables.values() for r in rows if r.rft != "none"]
    return list(dict.fromkeys(seen))


def _differences(recipe, final) -> str:
    """How an RFT recipe differs from the final one, besides its RFT (e.g. ``turns single``)."""
    mine, theirs = recipe.to_dict(), final.to_dict()
    return ", ".join(f"{k} {v}" for k, v in mine.items() if k != "rft" and theirs.get(k) != v)


def rft_table(study: Study) -> Table | None:
    """The RFT effect table, None when no RFT recipe has an ``rft.json``."""
    rows, seeds = [], 0
    for recipe in rft_recipes(study):
        found = inputs.rft_summaries(study, recipe)
        if found:
            seeds = max(seeds, len(found))
            extra = _differences(recipe, study.final)
            rows.append(_row(RFT_EFFECT, rft_name(recipe.rft) + (f" ({extra})" if extra else ""),
                             [rft_values(s) for s in found.values()], recipe))
    if not rows:
        return None
    caption = (f"What RFT changes (profile {study.profile}): mean greedy reward on held-out prompts (the test "
               "split's action turns, ground-truth history) before and after RFT, under the run's own reward "
               "(DPO: SSR) and the hard reward of eq. 6 (exact answer); groups with reward spread: the share of "
               "GRPO/GSPO groups whose G rewards were not all equal (eq. 4 gives a group without spread no "
               f"advantage); mean ± 95% t-interval over {seeds} seed(s).")
    return _table(RFT_EFFECT, rows, caption, len(study.seeds))


def build(study: Study, runs: dict) -> dict[str, Table]:
    """The tables of ``plan.own_table_keys`` by key (the RFT table needs each RFT run's ``rft.json``)."""
    tables = {LEARNING.key: learning_table(study, runs, inputs.stage_metrics(study))}
    rft = rft_table(study)
    if rft is not None:
        tables[RFT_EFFECT.key] = rft
    return tables
