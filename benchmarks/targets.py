"""Issue 14's targets against one run of the DAG: the table of the README's "What is built".

    python benchmarks/targets.py [--config config.yaml] [--profile tiny] [--out FILE]

Run from the checkout whose ``results/<profile>`` and ``reports/<profile>`` the run left. Reads
the data checks (``benchmarks/results/visibility.json``, ``stated_facts.json``), each seed's
``metrics.json`` of the final recipe, of its SFT-only and Step-I-only stages and of its models fed
blank images, every RFT run's ``rft.json``, Table IV's ``metrics.json`` (expert divergence and
routing entropy), the claims' paired intervals (computed as the report computes them) and
``benchmarks/results/dag_<profile>.json``. Prints one markdown row per item (target, this run,
holds) and writes the figures as JSON to ``--out`` (default
``benchmarks/results/targets_<profile>.json``).

The issue's words, read as numbers where it gives none (``READINGS``): SFT only is "well above"
Step I only when it is at least 0.1 higher in action accuracy; experts "diverge" when the top-1
rows' mean relative distance between experts is at least 0.01; blank images must stay at most
0.25 on every seed.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))

from socialnav_moe import config  # noqa: E402
from socialnav_moe.io import read_json, read_jsonl_lines, write_json  # noqa: E402

READINGS = {"final_mean": 0.6, "final_each": 0.5,
            "blank_each": 0.25, "sft_above_step1": 0.1, "reward_spread": 0.5, "divergence": 0.01,
            "paired_half_width": 0.05, "wall_seconds": 45 * 60}


def _row(item: str, target: str, value: str, holds: bool | None) -> dict:
    return {"item": item, "target": target, "value": value, "holds": holds}


def _seeds(values: list[float]) -> str:
    return f"{statistics.fmean(values):.3f} ({', '.join(f'{v:.3f}' for v in values)})"


def data_checks(results: Path) -> list[dict]:
    """Item 1 from the two data-check files (the rows the dataset report shows)."""
    from socialnav_moe.report.data_checks import STATED_TARGET, VISIBILITY_TARGET, stated_rows, visibility_rows

    rows = []
    vis, stated = results / "visibility.json", results / "stated_facts.json"
    if vis.is_file():
        acc = [a for _, a, _, _ in visibility_rows(read_json(vis), vis)]
        rows.append(_row("1. visibility", "every fact a probe reads at >= 0.9",
                         f"{min(acc):.3f}-{max(acc):.3f} ({len(acc)} facts)",
                         min(acc) >= VISIBILITY_TARGET))
    if stated.is_file():
        share = stated_rows(read_json(stated), stated)[0][1]
        rows.append(_row("1. stated facts", "the label follows for >= 0.95 of the test scenes",
                         f"{share:.3f}", share >= STATED_TARGET))
    return rows


def _actions(runs: list[dict]) -> list[float]:
    return [float(m["action_accuracy"]) for m in runs if m.get("action_accuracy") is not None]


def learning(study, stages: dict[str, list[dict]], runs: list[dict]) -> list[dict]:
    """Item 2: the final recipe per seed, its models fed blank images, SFT only vs Step I only."""
    from socialnav_moe.report import inputs

    rows = []
    final = _actions(runs)
    if final:
        rows.append(_row("2. final recipe", ">= 0.6 on the mean, >= 0.5 on every seed", _seeds(final),
                         statistics.fmean(final) >= READINGS["final_mean"] and min(final) >= READINGS["final_each"]))
    blank = _actions(stages.get(inputs.BLANK_IMAGES_ROW, []))
    if blank:
        rows.append(_row("2. blank images", "<= 0.25", _seeds(blank), max(blank) <= READINGS["blank_each"]))
    sft = _actions(stages.get(inputs.SFT_ONLY, []))
    step1 = _actions(stages.get(inputs.STEP_I_ONLY, []))
    if sft and step1:
        a, b = statistics.fmean(sft), statistics.fmean(step1)
        rows.append(_row("2. SFT only vs Step I only", "well above (>= 0.1)", f"{a:.3f} against {b:.3f}",
                         a - b >= READINGS["sft_above_step1"]))
    return rows


def _train_prompts(profile: str, dataset: str) -> int | None:
    path = config.results_root(profile) / "data" / dataset / "train.jsonl"
    return len(read_jsonl_lines(path)) if path.is_file() else None


def rft(study) -> list[dict]:
    """Item 3, RFT: prompts and epochs of every run, the share of groups with a reward spread."""
    from socialnav_moe.report import effects, inputs

    spreads, complete, shown = [], [], set()
    for recipe in effects.rft_recipes(study):
        for summary in inputs.rft_summaries(study, recipe).values():
            if summary.get("groups_with_reward_spread") is not None:
                spreads.append(float(summary["groups_with_reward_spread"]))
            prompts, epochs = summary.get("prompts"), (summary.get("settings") or {}).get("epochs")
            need = _train_prompts(study.profile, recipe.dataset)
            shown.add(f"{prompts} of {need} prompts" if need is not None else f"{prompts} prompts")
            complete.append(prompts is not None and prompts == need and (epochs or 0) >= 1)
    if not complete:
        return []
    value = "; ".join(sorted(shown))
    if spreads:
        value += f"; groups with a reward spread {min(spreads):.3f}-{max(spreads):.3f}"
    holds = all(complete) and bool(spreads) and min(spreads) >= READINGS["reward_spread"]
    return [_row("3. RFT", "every prompt, >= 1 epoch; >= 0.5 of the groups with a reward spread", value, holds)]


def moe(study, runs: dict) -> list[dict]:
    """Item 3, MoE fine-tuning: Table IV's expert divergence and routing entropy (``runs``: the
    per-seed metrics the report's tables read)."""
    recipes = [r for r in study.tables.get("table4_topk", []) if r.experts > 1]
    div = {r: [m["expert_divergence"] for m in runs[r] if m.get("expert_divergence") is not None] for r in recipes}
    ent = [m["routing_entropy"] for r in recipes for m in runs[r] if m.get("routing_entropy") is not None]
    top1 = [statistics.fmean(v) for r, v in div.items() if v and r.top_k == 1]
    full = [statistics.fmean(v) for r, v in div.items() if v and r.top_k == r.experts]
    if not top1:
        return []
    value = f"divergence top-1 {min(top1):.3f}-{max(top1):.3f}"
    value += f"; k = E {min(full):.3f}-{max(full):.3f}" if full else ""
    value += f"; routing entropy {min(ent):.2f}-{max(ent):.2f} nats" if ent else ""
    return [_row("3. MoE fine-tuning", "experts diverge; divergence and routing entropy reported", value,
                 min(top1) >= READINGS["divergence"] and len(ent) > 0)]


def claims(study, tables: dict, runs: dict) -> list[dict]:
    """Item 4: the half-widths of the claims' paired action-accuracy intervals (``tables``,
    ``runs``: the report's tables and their per-seed metrics)."""
    from socialnav_moe.report import claims as C
    from socialnav_moe.report import inputs

    results = C.evaluate_all(inputs.paper_results()["claims"], tables, inputs.scene_scores(study, runs))
    halves = [(p.hi - p.lo) / 2 for r in results for o in r.outcomes
              if o.paired and (p := o.paired.get("action")) is not None and p.lo is not None]
    if not halves:
        return []
    return [_row("4. paired intervals", "action-accuracy half-width <= 0.05",
                 f"{min(halves):.3f}-{max(halves):.3f} ({len(halves)} comparisons)",
                 max(halves) <= READINGS["paired_half_width"])]


def time_row(path: Path) -> list[dict]:
    """Item 5 from ``dag_<profile>.json``."""
    if not path.is_file():
        return []
    d = read_json(path)
    parts = d.get("parts") or []
    how = f"{len(parts)} parts" if parts else "one part"
    value = (f"{d['wall_seconds'] / 3600:.2f} h of wall time, {how}, "
             f"{'clean' if d.get('clean') else 'not clean'} ({d.get('git_commit', '?')[:7]})")
    return [_row("5. time", "`reports/all` in <= 45 min", value,
                 bool(d.get("clean")) and d["wall_seconds"] <= READINGS["wall_seconds"])]


def markdown(rows: list[dict]) -> str:
    yes = {True: "yes", False: "no", None: "n/a"}
    lines = ["| item | target | this run | holds |", "|---|---|---|---|"]
    lines += [f"| {r['item']} | {r['target']} | {r['value']} | {yes[r['holds']]} |" for r in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="config.yaml")
    ap.add_argument("--profile", default=None, help="default: the config's profile")
    ap.add_argument("--results", type=Path, default=ROOT / "benchmarks" / "results",
                    help="folder of the data-check and dag_<profile> JSON files")
    ap.add_argument("--out", type=Path, default=None)
    args = ap.parse_args(argv)
    from socialnav_moe.report import inputs
    from socialnav_moe.report.assemble import build_tables
    from socialnav_moe.report.inputs import Study

    cfg = config.load(args.config)
    study = Study.of(cfg, args.profile or cfg["profile"])
    # every table's metrics, read once: the claims, Table IV and (where a table has it) the final recipe
    tables, runs = build_tables(study, inputs.selected_tables(study, None), [])
    final = runs.get(study.final) or inputs.load_runs(study, [study.final])[study.final]
    rows = [*data_checks(args.results), *learning(study, inputs.stage_metrics(study), final),
            *rft(study), *moe(study, runs), *claims(study, tables, runs),
            *time_row(args.results / f"dag_{study.profile}.json")]
    print(markdown(rows))
    out = args.out or args.results / f"targets_{study.profile}.json"
    result = {"profile": study.profile, "readings": READINGS, "rows": rows}
    write_json(out, result)
    return result


if __name__ == "__main__":
    main()
