"""benchmarks/dag_bench.py: the jobs and the wall time read from Snakemake's output, one run or
the parts of a resumed one."""

import pytest
from conftest import benchmark_module


@pytest.fixture(scope="module")
def D():
    with benchmark_module("dag_bench") as mod:
        yield mod


def _log(rule: str, jobid: int, start: str, end: str, elapsed: str) -> str:
    return (f"[Wed Dec 16 {start} 2026]\nlocalrule {rule}:\n    output: x\n    jobid: {jobid}\n"
            f"[Wed Dec 16 {end} 2026]\nFinished jobid: {jobid} (Rule: {rule})\n"
            f"Elapsed time: {elapsed}\n")


def test_parts_of_a_resumed_run_add_up(D, monkeypatch):
    first = _log("sft", 3, "20:00:00", "20:06:40", "1:35:51.5")
    second = _log("report_table", 7, "22:30:00", "22:30:05", "0:09:10")
    assert [j["seconds"] for j in D.parse_jobs(first)] == [400.0]
    assert D.elapsed_seconds(first) == 5751.5 and D.elapsed_seconds(second) == 550.0
    monkeypatch.setattr(D, "git_commit", lambda: "abc")
    out = D.summary("tiny", 2, [first, second], [5751.5, 550.0], False, {"noop_rerun_seconds": 2.0})
    assert out["wall_seconds"] == 6301.5 and out["jobs"] == 2 and out["clean"] is False
    assert out["per_rule"] == {"report_table": {"jobs": 1, "job_seconds": 5.0},
                               "sft": {"jobs": 1, "job_seconds": 400.0}}
    assert out["parts"] == [{"wall_seconds": 5751.5, "jobs": 1}, {"wall_seconds": 550.0, "jobs": 1}]
    assert out["noop_rerun_seconds"] == 2.0


def test_a_killed_part_counts_the_span_of_its_stamps(D, monkeypatch):
    killed = _log("sft", 3, "13:12:00", "13:14:00", "0:00:00").split("Elapsed")[0] + (
        "[Wed Dec 16 15:52:30 2026]\nlocalrule align:\n    output: y\n    jobid: 9\n")
    assert D.part_seconds(killed) == (2 * 3600 + 40 * 60 + 30.0, True)
    assert D.part_seconds(_log("sft", 3, "20:00:00", "20:06:40", "0:09:10")) == (550.0, False)
    monkeypatch.setattr(D, "git_commit", lambda: "head")
    second = _log("report_table", 7, "16:03:00", "16:03:05", "1:24:00")
    walls, stopped = zip(*map(D.part_seconds, [killed, second]))
    out = D.summary("tiny", 2, [killed, second], list(walls), False, {}, "abc", list(stopped))
    assert out["parts"] == [{"wall_seconds": 9630.0, "jobs": 1, "stopped": True},
                            {"wall_seconds": 5040.0, "jobs": 1}]
    assert out["jobs"] == 2 and out["git_commit"] == "abc"      # the unfinished align is no job


def test_the_commit_measured_is_the_one_before_the_run(D, monkeypatch):
    """The run rewrites the tracked report, so HEAD read afterwards would say -dirty."""
    monkeypatch.setattr(D, "git_commit", lambda: "abc-dirty")
    log = _log("sft", 3, "20:00:00", "20:06:40", "0:06:40")
    assert D.summary("tiny", 2, [log], [400.0], True, {}, "abc")["git_commit"] == "abc"
    assert D.summary("tiny", 2, [log], [400.0], True, {})["git_commit"] == "abc-dirty"
    assert {"pretrain_lm", "probe_lm", "align"} <= D.FOUNDATION


def test_a_stopped_run_keeps_its_log(D, monkeypatch, tmp_path, capsys):
    """Snakemake's output streams into dag_<profile>.log, so a run that fails or is stopped
    leaves the first part of a later ``--summarize``."""
    import subprocess
    import sys

    part = _log("sft", 3, "20:00:00", "20:06:40", "0:06:40")

    def fake_run(cmd, cwd, stdout, stderr, text):
        assert stderr is subprocess.STDOUT
        stdout.write(part + "Error in rule rft\n")
        return subprocess.CompletedProcess(cmd, 1)

    monkeypatch.setattr(D, "ROOT", tmp_path)
    monkeypatch.setattr(D, "git_commit", lambda: "abc")
    monkeypatch.setattr(D.subprocess, "run", fake_run)
    monkeypatch.setattr(sys, "argv", ["dag_bench.py", "--profile", "smoke"])
    assert D.main() == 1
    log = (tmp_path / "benchmarks" / "results" / "dag_smoke.log").read_text()
    assert log.startswith(part) and "Error in rule rft" in capsys.readouterr().err
    assert [j["seconds"] for j in D.parse_jobs(log)] == [400.0]
