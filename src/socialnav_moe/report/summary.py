"""``python -m socialnav_moe report-summary``: the results at a glance, ``OUT/summary.md``.

Rendered from what a run wrote, never typed by hand: the learning table
(``OUT/tables/learning.csv``: the final recipe and its stages, blank images, the constant
answer), the claims table (``OUT/tables/claims.csv``: each claim's verdict) and, where given,
the DAG's record of ``benchmarks/dag_bench.py`` (wall time, whether the run was clean, the
foundation's share, time per rule) and that of ``make foundation`` (``dag_bench.py
--foundation``: what the foundation costs from scratch, where the run took it shipped). The
README links to it, so no result figure in the README can drift from the committed run.
"""

from __future__ import annotations

import csv
import io
from pathlib import Path

from socialnav_moe.io import atomic_path, read_json, read_text
from socialnav_moe.plan import BLANK_IMAGES_ROW, CLAIMS, LEARNING_TABLE, SFT_ONLY, STEP_I_ONLY
from socialnav_moe.report.effects import CONSTANT_ROW, FINAL_ROW

LEARNING_ROWS = (FINAL_ROW, SFT_ONLY, STEP_I_ONLY, BLANK_IMAGES_ROW, CONSTANT_ROW)  # shown, in this order


def read_csv(path: Path) -> list[dict[str, str]]:
    return list(csv.DictReader(io.StringIO(read_text(path, expected="a CSV table"))))


def _cell(row: dict, key: str) -> str:
    """``mean ± half`` (or the mean alone with one seed) of a table's ``key`` columns."""
    mean, hi = row.get(f"{key}_mean") or "", row.get(f"{key}_ci_high") or ""
    if not mean:
        return ""
    return f"{float(mean):.3f} ± {float(hi) - float(mean):.3f}" if hi else f"{float(mean):.3f}"


def learning_lines(rows: list[dict]) -> list[str]:
    by_name = {r["Model"]: r for r in rows}
    out = ["| model | action accuracy | with the annotated earlier answers | SMS | seeds |", "|---|---:|---:|---:|---:|"]
    for name in LEARNING_ROWS:
        r = by_name.get(name)
        if r is not None:
            out.append(f"| {name} | {_cell(r, 'action_accuracy')} | {_cell(r, 'truth_history_action_accuracy')} | "
                       f"{_cell(r, 'sms')} | {r.get('action_accuracy_n') or ''} |")
    return out


def claim_verdicts(rows: list[dict]) -> dict[str, tuple[str, str]]:
    """Claim id -> (what the paper says, the claim's verdict), from the claims table (its last
    column is the claim's verdict; a claim with several comparisons spans several rows)."""
    out: dict[str, tuple[str, str]] = {}
    for r in rows:
        values = list(r.values())
        text = r.get("the paper says") or out.get(r["claim"], ("", ""))[0]
        out[r["claim"]] = (text, values[-1])
    return out


def claims_lines(rows: list[dict], forest: bool) -> list[str]:
    """The claims' verdict counts and the decided ones (``forest``: link the forest plot)."""
    verdicts = claim_verdicts(rows)
    counts = {v: sum(x == v for _, x in verdicts.values()) for v in ("agrees", "disagrees", "inconclusive")}
    plot = ", [figures/claims.png](figures/claims.png)" if forest else ""
    out = [f"Of the paper's {len(verdicts)} claims, {counts['agrees']} agree, {counts['disagrees']} disagree and "
           f"{counts['inconclusive']} are inconclusive (verdict on SMS, paired 95% intervals: "
           f"[tables/claims.md](tables/claims.md){plot})."]
    decided = [(cid, text, v) for cid, (text, v) in verdicts.items() if v != "inconclusive"]
    if decided:
        out += [""] + [f"- {cid} ({text}): **{v}**" for cid, text, v in decided]
    return out


def _hours(seconds: float) -> str:
    return f"{seconds:,.0f} s ({seconds / 3600:.2f} h)"


def _job_seconds(record: dict) -> float:
    return sum(r["job_seconds"] for r in record.get("per_rule", {}).values())


def _parts(record: dict) -> int:
    return len(record.get("parts") or []) or 1


def _clean(record: dict) -> str:
    return "yes" if record.get("clean") else "no"


def _commit(record: dict) -> str:
    return record.get("git_commit", "?")[:12]


def time_lines(dag: dict, scratch: dict | None = None) -> list[str]:
    """The time section: the run's record ``dag``; ``scratch``: the foundation built from scratch."""
    total, foundation = _job_seconds(dag), dag.get("foundation_job_seconds")
    out = [f"- wall time: {_hours(dag['wall_seconds'])} on {dag['cores']} cores, {dag['jobs']} jobs in "
           f"{_parts(dag)} part(s); clean: {_clean(dag)} (commit `{_commit(dag)}`, {dag.get('date', '?')})"]
    if total and foundation is not None:
        out.append(f"- job seconds: {total:,.0f}, of which the foundation (data, tokenizer, towers, language "
                   f"models, Step I) {foundation:,.0f} ({foundation / total:.0%})")
    if scratch is not None:
        out.append(f"- the foundation from scratch (`make foundation`, commit `{_commit(scratch)}`, {_parts(scratch)} "
                   f"part(s); clean: {_clean(scratch)}): {scratch['jobs']} jobs, {_job_seconds(scratch):,.0f} job "
                   f"seconds, critical path {_hours(scratch['critical_path_seconds'])}")
    if dag.get("critical_path_seconds"):
        out.append(f"- critical path (a core for every job that can run): {_hours(dag['critical_path_seconds'])}")
    if dag.get("noop_rerun_seconds") is not None:
        out.append(f"- a rerun with nothing to do: {dag['noop_rerun_seconds']} s")
    top = sorted(dag.get("per_rule", {}).items(), key=lambda kv: -kv[1]["job_seconds"])[:8]
    out += ["", "| rule | jobs | job seconds |", "|---|---:|---:|"]
    out += [f"| {rule} | {r['jobs']} | {r['job_seconds']:,.0f} |" for rule, r in top]
    return out


def render(profile: str, tables: Path, dag: dict | None, dag_name: str | None = None,
           foundation: dict | None = None, foundation_name: str | None = None) -> str:
    """The summary's markdown from the tables folder, the DAG record and the foundation's."""
    sources = ["this folder's tables", *(f"`{n}`" for n in (dag_name, foundation_name) if n)]
    lines = [f"# Results of the {profile} profile", "",
             "Rendered by `python -m socialnav_moe report-summary` from "
             + (", ".join(sources[:-1]) + " and " if len(sources) > 1 else "") + sources[-1]
             + "; every table sets the paper's numbers beside ours.",
             "", "## What the models learn", "",
             "Exact-action accuracy on the test split (mean ± 95% t-interval over the seeds), from "
             "[tables/learning.md](tables/learning.md):", "", *learning_lines(read_csv(tables / f"{LEARNING_TABLE}.csv")),
             "", "## The claims at a glance", "",
             *claims_lines(read_csv(tables / f"{CLAIMS}.csv"), (tables.parent / "figures" / "claims.png").is_file())]
    if dag is not None:
        lines += ["", "## Time", "", *time_lines(dag, foundation)]
    return "\n".join(lines) + "\n"


def main(args, ctx) -> int:
    out = Path(args.out)
    dag = read_json(args.dag) if args.dag else None
    foundation = read_json(args.foundation) if args.foundation else None
    text = render(ctx.profile, out / "tables", dag, args.dag, foundation, args.foundation)
    with atomic_path(out / "summary.md") as tmp:
        tmp.write_text(text, encoding="utf-8")
    return 0
