"""``python -m socialnav_moe report``: the paper's tables, the claims, the figures and one page.

Reads the results tree of a profile (:mod:`socialnav_moe.plan` lists the files, :mod:`.inputs` reads them),
writes ``OUT/tables/<table>.{md,csv,tex}`` (the nine tables, ``claims``, and the ``learning`` and
``rft_effect`` tables of :mod:`socialnav_moe.report.effects`), ``OUT/figures/*.png``
and ``OUT/index.html``, and logs ``OUT`` as the artifacts of one MLflow run (rule ``report``).
``--tables T [T ...]`` builds only those tables (``claims``: the claims table, which needs them
all), without figures or page, in one MLflow run of its own (rule ``report_table``). A missing input stops it with one line naming the
file (exit 2) before anything is written.
"""

from __future__ import annotations

import datetime
import sys
from pathlib import Path

from socialnav_moe import plan
from socialnav_moe.plan import Study
from socialnav_moe.report import inputs
from socialnav_moe.report.tables import MAIN_METRIC, SPECS, Table, summarize_metric

FIGURE_METRICS = ("sms", "sbert_cos", "bertscore_f1", "action_accuracy", "acceptable_rate")


def build_tables(study: Study, keys: list[str], baselines: list[inputs.Baseline]
                 ) -> tuple[dict[str, Table], dict]:
    """The tables ``keys`` and the per-seed metrics of their recipes (which the claims reuse); each
    table over its own seeds (``Study.seeds_of``)."""
    from socialnav_moe.report.tables import build_table

    runs = inputs.load_runs(study, [r for k in keys for r in study.tables[k]])
    extra = {b.label: b.metrics for b in baselines} | inputs.stage_metrics(study)
    paper = inputs.paper_results()
    def seeds_in(k: str) -> dict:
        keep = set(study.seeds_of(k))
        return {label: [m for m in rows if m.get("seed") in keep or m.get("seed") is None]
                for label, rows in extra.items()}

    tables = {k: build_table(SPECS[k], paper[k], study.tables[k], inputs.table_runs(study, k, runs),
                             study.profile, len(study.seeds_of(k)),
                             seeds_in(k) if k in plan.STAGE_ROW_TABLES else None) for k in keys}
    return tables, runs


def _summaries(runs: list[dict], keys=FIGURE_METRICS) -> dict:
    from socialnav_moe.report.tables import ACCURACY
    metrics = {m.key: m for m in ACCURACY}
    return {k: summarize_metric(runs, metrics[k]) for k in keys}


def _rewards(summaries: dict[int, dict]) -> dict | None:
    """Mean greedy reward before and after RFT over the seeds (every reward in ``rft.json``)."""
    from socialnav_moe.report.stats import summarize

    if not summaries:
        return None
    out = {}
    for when in ("before", "after"):
        greedy = [d.get(f"reward_{when}", {}).get("greedy", {}) for d in summaries.values()]
        names = list(dict.fromkeys(k for g in greedy for k in g))
        out[f"{when} RFT"] = {n: summarize(g.get(n) for g in greedy) for n in names}
    return out


def build_figures(study: Study, out: Path, baselines: list[inputs.Baseline]) -> tuple[list, list[str]]:
    """Every figure; returns ``([page.Figure], notes)``."""
    from socialnav_moe.report import figures as F
    from socialnav_moe.report.curves import read_curves
    from socialnav_moe.report.page import Figure

    fig_dir, notes, made = out / "figures", [], []
    seeds, final, profile = study.seeds, study.final, study.profile
    test, images = inputs.load_test(profile), plan.images_dir(profile)
    preds = inputs.load_predictions(study, final)
    first = preds[seeds[0]]
    models = {F.OURS: first} | {b.label: b.predictions for b in baselines if b.predictions}
    items = F.samples(models, test, images)
    F.outputs_figure(fig_dir / "outputs.png", items, list(models))
    made.append(Figure("figures/outputs.png", f"Model outputs on test images (seed {seeds[0]}): blue the "
                       "annotated action, red ours" + (", other colours: " + ", ".join(list(models)[1:])
                                                       if len(models) > 1 else "") + "; one image per annotated direction."))
    if "rft" in plan.figure_names(final):
        base = plan.no_rft(final)
        runs = inputs.load_runs(study, [final, base])
        pairs = F.samples({"with RFT": first, "without RFT": inputs.load_predictions(study, base)[seeds[0]]},
                          test, images)
        differ = [s for s in pairs if s.action("with RFT") != s.action("without RFT")]
        rewards = _rewards(inputs.rft_summaries(study, final))
        if rewards is None:
            notes.append(f"no rft.json for {final.slug}: the RFT figure shows no reward panel")
        F.rft_figure(fig_dir / "rft.png", {"with RFT": _summaries(runs[final]), "without RFT": _summaries(runs[base])},
                     rewards, (differ or pairs)[:2])
        made.append(Figure("figures/rft.png", f"With RFT ({final.rft}) vs without, otherwise the final recipe: "
                           "test metrics (95% CI over seeds), reward before/after RFT, example answers."))
    else:
        notes.append("the final recipe has no RFT: no RFT figure")
    cases = F.failure_cases(F.samples({F.OURS: first}, test, images), 4)
    F.failures_figure(fig_dir / "failures.png", cases)
    made.append(Figure("figures/failures.png", "Failure cases: the test images where our action is farthest "
                       "from the annotated one, and whether it is still one of the scene's acceptable actions."))
    kinds, shares = F.routing_shares([r for rows in preds.values() for r in rows])
    F.routing_figure(fig_dir / "routing.png", kinds, shares,
                     f"Expert routing, {final.experts} experts top-{final.top_k} (mean over test dialogues and seeds)")
    made.append(Figure("figures/routing.png", "Share of tokens per expert for each dialogue turn kind "
                       "(MoE layers averaged); dashed: a uniform split."))
    curves, note = read_curves(profile, final, seeds)
    if note:
        notes.append(f"training curves: {note}")
    F.curves_figure(fig_dir / "training_curves.png", curves, note)
    made.append(Figure("figures/training_curves.png", "Training curves of the final recipe, one line per "
                       "seed, from the MLflow store: the loss of align, SFT and MoE fine-tuning; for GRPO/GSPO "
                       "the mean reward per step and the KL to the reference policy (its loss is noise by "
                       "construction); for DPO its loss."))
    return made, notes


def claim_results(study: Study, tables: dict, runs: dict) -> tuple[list, dict]:
    """The claims checked on the built tables, paired on the runs' per-scene scores, with the
    training variance of the recipes (and the final recipe's SFT stage) run with enough seeds."""
    from socialnav_moe.report import claims as C

    scenes = inputs.scene_scores(study, runs)
    tv = C.replicate_variance(scenes, list(runs), [inputs.stage_scores(study, plan.SFT_ONLY)])
    return C.evaluate_all(inputs.paper_results()["claims"], tables, scenes, tv), tv


def write_report(study: Study, out: Path, baselines: list[inputs.Baseline], commit: str, date: str) -> dict:
    from socialnav_moe.report import claims as C
    from socialnav_moe.report import effects, page
    from socialnav_moe.report.forest import forest_figure
    from socialnav_moe.report.formats import write_table

    keys = plan.selected_tables(study, None)
    tables, runs = build_tables(study, keys, baselines)
    results, tv = claim_results(study, tables, runs)
    grid = C.claims_grid(results, tv=tv)
    ours = effects.build(study, runs)
    for t in [*ours.values(), *tables.values(), grid]:
        write_table(t, out / "tables")
    figs, notes = build_figures(study, out, baselines)
    forest_figure(out / "figures" / "claims.png", results)
    figs.insert(0, page.Figure("figures/claims.png", "The paper's claims, comparison by comparison: our paired "
                               "difference A - B (A: the row the paper says is better) with its 95% interval, "
                               "SMS and exact-action accuracy; shaded: the paper's direction; diamond: the "
                               "paper's own SMS difference."))
    if not any(b.label in ("GPT-4o", "Claude") for b in baselines):
        notes.insert(0, "GPT-4o and Claude: the paper's reported values only (no baseline metrics given)")
    dataset = [page.Figure(plan.DATASET_FIGURES[0], "SNEI-style dataset examples (test scenes with their dialogues)."),
               page.Figure(plan.DATASET_FIGURES[1], "One training image under each augmentation.")]
    text = page.render(study.profile, commit, date, study.seeds, MAIN_METRIC, grid, ours | tables, figs,
                       dataset, (out / plan.DATASET_TABLE).read_text(encoding="utf-8"), notes)
    page.write(out / "index.html", text)
    return {v: sum(r.verdict == v for r in results) for v in (C.AGREES, C.DISAGREES, C.INCONCLUSIVE)}


def commit_text(limit: int = 10) -> str:
    """The commit the report was built from; a ``-dirty`` one names the files that differed."""
    from socialnav_moe import tracking

    changed = tracking.git_changed_files()
    if not changed:
        return tracking.git_commit()
    more = f", and {len(changed) - limit} more" if len(changed) > limit else ""
    return f"{tracking.git_commit()} (tracked files that differed: {', '.join(changed[:limit])}{more})"


def main(args, ctx) -> int:
    import matplotlib
    matplotlib.use("Agg")
    from socialnav_moe import tracking

    study = ctx.study
    profile, out = study.profile, Path(args.out)
    wanted = [t for spec in (args.tables or []) for t in spec.split(",") if t]
    plan.selected_tables(study, wanted)  # unknown names fail here
    inputs.check_exists(plan.required_inputs(study, out, wanted or None))
    known = [r["model"] for k in SPECS for r in inputs.paper_results().get(k, {}).get("rows", []) if "model" in r]
    baselines = inputs.discover_baselines(profile, known) + [inputs.parse_baseline(b, study)
                                                             for b in args.baseline or []]
    if wanted:
        with tracking.run("report_table", profile, params={"tables": wanted, "out": str(out)}):
            return _partial(study, out, wanted, baselines)
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    verdicts = write_report(study, out, baselines, commit_text(), date)
    params = {"seeds": list(study.seeds), "out": str(out), "baselines": [b.label for b in baselines],
              "final": study.final.slug}
    with tracking.run("report", profile, params=params) as ml:
        ml.log_metrics({f"claims_{k}": v for k, v in verdicts.items()})
        ml.log_artifacts(str(out), artifact_path="report")
    print(f"report {profile}: claims {verdicts} -> {out / 'index.html'}", file=sys.stderr)
    return 0


def _partial(study: Study, out: Path, wanted: list[str], baselines: list) -> int:
    from socialnav_moe.report import claims as C
    from socialnav_moe.report.formats import write_table

    keys = plan.selected_tables(study, wanted)
    tables, runs = build_tables(study, keys, baselines)
    for k in dict.fromkeys(wanted):
        if k == plan.CLAIMS:
            results, tv = claim_results(study, tables, runs)
            write_table(C.claims_grid(results, tv=tv), out / "tables")
        else:
            write_table(tables[k], out / "tables")
    print(f"report {study.profile}: {', '.join(dict.fromkeys(wanted))} -> {out / 'tables'}", file=sys.stderr)
    return 0
