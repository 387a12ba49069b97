"""reports/<profile>/summary.md: rendered from the run's tables and DAG record, never by hand."""

import csv
import json
from pathlib import Path

from socialnav_moe import cli
from socialnav_moe.report import summary as S

ROOT = Path(__file__).resolve().parents[1]


def _csv(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def test_the_summary_reads_the_tables_and_the_dag_record(tmp_path):
    tables = tmp_path / "reports" / "smoke" / "tables"
    _csv(tables / "learning.csv", [
        {"Model": S.FINAL_ROW, "action_accuracy_mean": "0.61", "action_accuracy_ci_high": "0.66",
         "action_accuracy_n": "3", "sms_mean": "0.9", "sms_ci_high": ""},
        {"Model": "Constant answer (training majority)", "action_accuracy_mean": "0.2", "action_accuracy_ci_high": "",
         "action_accuracy_n": "1", "sms_mean": "", "sms_ci_high": ""}])
    _csv(tables / "claims.csv", [
        {"claim": "a", "the paper says": "A wins", "comparison": "x", "claim verdict": "disagrees"},
        {"claim": "a", "the paper says": "", "comparison": "y", "claim verdict": "disagrees"},
        {"claim": "b", "the paper says": "B wins", "comparison": "z", "claim verdict": "inconclusive"}])
    dag = {"wall_seconds": 3600.0, "cores": 2, "jobs": 10, "clean": True, "git_commit": "abc", "date": "d",
           "foundation_job_seconds": 300.0, "per_rule": {"align": {"jobs": 1, "job_seconds": 300.0},
                                                        "sft": {"jobs": 2, "job_seconds": 100.0}}}
    (tmp_path / "dag.json").write_text(json.dumps(dag))
    scratch = {"jobs": 12, "clean": True, "git_commit": "def", "per_rule": {"align": {"jobs": 4, "job_seconds": 8900.0},
                                                           "pretrain_vision": {"jobs": 8, "job_seconds": 15000.0}},
               "critical_path_seconds": 8280.0, "parts": [{}, {}, {}]}
    (tmp_path / "foundation.json").write_text(json.dumps(scratch))
    assert cli.main(["report-summary", "--config", str(ROOT / "config.yaml"), "--profile", "smoke",
                     "--out", str(tables.parent), "--dag", str(tmp_path / "dag.json"),
                     "--foundation", str(tmp_path / "foundation.json")]) == 0
    text = (tables.parent / "summary.md").read_text()
    assert f"| {S.FINAL_ROW} | 0.610 ± 0.050 |  | 0.900 | 3 |" in text
    assert "Of the paper's 2 claims, 0 agree, 1 disagree and 1 are inconclusive" in text
    assert "- a (A wins): **disagrees**" in text and "- b (" not in text
    assert "3,600 s (1.00 h) on 2 cores, 10 jobs in 1 part(s); clean: yes" in text
    assert "the foundation (data, tokenizer, towers, language models, Step I) 300 (75%)" in text
    assert text.index("| align | 1 | 300 |") < text.index("| sft | 2 | 100 |")
    assert ("the foundation from scratch (`make foundation`, commit `def`, 3 part(s); clean: yes): 12 jobs, "
            "23,900 job seconds, critical path 8,280 s (2.30 h)") in text


def test_the_committed_summary_is_what_its_run_renders():
    """The figures the README links to cannot drift from the committed run's tables."""
    out = ROOT / "reports" / "tiny"
    dag = ROOT / "benchmarks" / "results" / "dag_tiny.json"
    scratch = ROOT / "benchmarks" / "results" / "foundation_tiny.json"
    rendered = S.render("tiny", out / "tables", json.loads(dag.read_text()), "benchmarks/results/dag_tiny.json",
                        *((json.loads(scratch.read_text()), "benchmarks/results/foundation_tiny.json")
                          if scratch.is_file() else ()))
    assert (out / "summary.md").read_text(encoding="utf-8") == rendered
