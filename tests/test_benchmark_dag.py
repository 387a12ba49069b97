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


STATS = ("Job stats:\njob             count\n------------  -------\nsft                 1\n"
         "report_table        1\ntotal               2\n\nSelect jobs to execute...\n")


def test_job_stats_read_snakemakes_plan(D):
    assert D.job_stats("Building DAG of jobs...\n" + STATS) == {"sft": 1, "report_table": 1}
    assert D.job_stats("Nothing to be done.\n") == {}


def test_a_resumed_run_is_clean_only_if_its_parts_ran_every_job(D):
    """Clean is read from the jobs the parts finished against the whole DAG, not asserted."""
    first = _log("sft", 3, "20:00:00", "20:06:40", "0:06:40")
    second = _log("report_table", 7, "22:30:00", "22:30:05", "0:00:05")
    jobs = D.parse_jobs(first) + D.parse_jobs(second)
    dag = D.job_stats(STATS)
    assert D.every_job_ran(jobs, dag)
    assert not D.every_job_ran(D.parse_jobs(second), dag)            # sft was kept from before
    assert not D.every_job_ran(jobs + D.parse_jobs(first), dag)      # sft ran twice
    assert not D.every_job_ran(jobs, {**dag, "rft": 1})             # a job never ran


def test_summarize_marks_a_resumed_run_clean_from_the_dry_run(D, monkeypatch, tmp_path, capsys):
    import json
    import sys

    logs = [tmp_path / "a.log", tmp_path / "b.log"]
    logs[0].write_text(STATS + _log("sft", 3, "20:00:00", "20:06:40", "0:00:00").split("Elapsed")[0])
    logs[1].write_text(_log("report_table", 7, "22:30:00", "22:30:05", "0:00:05"))
    monkeypatch.setattr(D, "ROOT", tmp_path)
    for dag, clean in ((D.job_stats(STATS), True), ({"sft": 1, "report_table": 2}, False)):
        monkeypatch.setattr(D, "full_dag", lambda profile, foundation=False, dag=dag: dag)
        monkeypatch.setattr(sys, "argv", ["dag_bench.py", "--summarize", *map(str, logs),
                                          "--commit", "abc"])
        (tmp_path / "benchmarks" / "results").mkdir(parents=True, exist_ok=True)
        assert D.main() == 0
        out = json.loads((tmp_path / "benchmarks" / "results" / "dag_tiny.json").read_text())
        assert out["clean"] is clean and out["resumed"] is True and out["jobs"] == 2
        assert out["parts"][0] == {"wall_seconds": 400.0, "jobs": 1, "stopped": True}
    capsys.readouterr()


def test_the_foundation_from_scratch_counts_a_job_rerun_in_a_later_part_once(D, monkeypatch, tmp_path, capsys):
    """`make foundation` built in parts: a job forced again in the second part is its last run."""
    import json
    import sys

    logs = [tmp_path / "a.log", tmp_path / "b.log"]
    logs[0].write_text(_log("check_visibility", 3, "18:33:00", "18:49:00", "0:21:00"))
    logs[1].write_text(_log("check_visibility", 4, "20:46:00", "21:07:00", "0:00:00").split("Elapsed")[0]
                       + _log("align", 5, "21:07:00", "21:37:00", "0:51:00").replace("output: x", "output: y"))
    seen = []
    monkeypatch.setattr(D, "ROOT", tmp_path)
    monkeypatch.setattr(D, "full_dag", lambda profile, foundation=False: seen.append(foundation) or
                        {"check_visibility": 1, "align": 1})
    monkeypatch.setattr(sys, "argv", ["dag_bench.py", "--foundation", "--summarize", *map(str, logs),
                                      "--commit", "abc"])
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    assert D.main() == 0 and seen == [True]
    out = json.loads((tmp_path / "benchmarks" / "results" / "foundation_tiny.json").read_text())
    assert out["clean"] is True and out["jobs"] == 2
    assert out["per_rule"]["check_visibility"] == {"jobs": 1, "job_seconds": 1260.0}    # the second run
    assert not (tmp_path / "benchmarks" / "results" / "dag_tiny.json").exists()
    capsys.readouterr()


def _main_with_fake_snakemake(D, monkeypatch, tmp_path, *argv) -> list[list[str]]:
    """``dag_bench.main()`` on ``argv`` with every Snakemake call faked (a run writes one finished
    sft job); returns the commands, with ``results/tiny/synth.done`` there before the run."""
    import subprocess
    import sys

    calls = []

    def fake_run(cmd, cwd, **kw):
        calls.append(cmd)
        if kw.get("stdout") is not None:
            kw["stdout"].write(_log("sft", 3, "20:00:00", "20:06:40", "0:06:40"))
        return subprocess.CompletedProcess(cmd, 0, stdout="Nothing to be done.", stderr="")

    kept = tmp_path / "results" / "tiny" / "synth.done"
    kept.parent.mkdir(parents=True)
    kept.write_text("before")
    monkeypatch.setattr(D, "ROOT", tmp_path)
    monkeypatch.setattr(D, "git_commit", lambda: "abc")
    monkeypatch.setattr(D.subprocess, "run", fake_run)
    monkeypatch.setattr(sys, "argv", ["dag_bench.py", *argv])
    assert D.main() == 0
    assert kept.read_text() == "before"                   # removes nothing
    return calls


def test_the_foundation_run_is_forced_and_removes_nothing(D, monkeypatch, tmp_path, capsys):
    run, noop = _main_with_fake_snakemake(D, monkeypatch, tmp_path, "--foundation")
    assert "--forceall" in run and "--forceall" not in noop
    assert run[-4:] == ["profile=tiny", "shipped_foundation=false", "--", "foundation/tiny/manifest.json"]
    assert (tmp_path / "benchmarks" / "results" / "foundation_tiny.json").is_file()
    capsys.readouterr()


def test_a_kept_part_does_not_overwrite_the_log_before_it(D, monkeypatch, tmp_path):
    monkeypatch.setattr(D, "ROOT", tmp_path)
    res = tmp_path / "benchmarks" / "results"
    assert D.part_log("dag_tiny", keep=True) == res / "dag_tiny.log"
    res.mkdir(parents=True)
    (res / "dag_tiny.log").write_text("part 1")
    assert D.part_log("dag_tiny", keep=False) == res / "dag_tiny.log"
    assert D.part_log("dag_tiny", keep=True) == res / "dag_tiny.part2.log"
    (res / "dag_tiny.part2.log").write_text("part 2")
    assert D.part_log("dag_tiny", keep=True) == res / "dag_tiny.part3.log"


def test_a_kept_part_unlocks_and_reruns_what_the_part_before_left_incomplete(D, monkeypatch, tmp_path, capsys):
    res = tmp_path / "benchmarks" / "results"
    res.mkdir(parents=True)
    (res / "dag_tiny.log").write_text("part 1")
    calls = _main_with_fake_snakemake(D, monkeypatch, tmp_path, "--keep")
    assert calls[0][-1] == "--unlock" and "--rerun-incomplete" in calls[1]
    assert (res / "dag_tiny.log").read_text() == "part 1"
    assert "Finished jobid: 3" in (res / "dag_tiny.part2.log").read_text()
    capsys.readouterr()


def _job(rule: str, jobid: int, start: str, end: str, inputs: str, outputs: str) -> str:
    ins = f"    input: {inputs}\n" if inputs else ""
    return (f"[Wed Dec 16 {start} 2026]\nrule {rule}:\n{ins}    output: {outputs}\n    jobid: {jobid}\n"
            f"[Wed Dec 16 {end} 2026]\nFinished jobid: {jobid} (Rule: {rule})\n")


def test_the_critical_path_is_the_longest_chain_of_dependent_jobs(D, monkeypatch):
    """a -> b, a -> c, (b, c) -> d: the chain through c (the longer), whichever order they ran;
    an input inside an output folder depends on its job."""
    log = (_job("a", 1, "20:00:00", "20:00:10", "", "r/a")
           + _job("c", 3, "20:00:10", "20:00:30", "r/a/model.safetensors", "r/c")
           + _job("b", 2, "20:00:30", "20:00:35", "r/a", "r/b, r/b2")
           + _job("d", 4, "20:00:35", "20:00:36", "r/b2, r/c/metrics.json", "r/d")
           + _job("e", 5, "20:00:36", "20:00:40", "", "r/e"))
    jobs = D.parse_jobs(log)
    assert jobs[2]["inputs"] == ["r/a"] and jobs[2]["outputs"] == ["r/b", "r/b2"]
    seconds, chain = D.critical_path(jobs)
    assert seconds == 31.0 and [c["rule"] for c in chain] == ["a", "c", "d"]
    assert chain[1] == {"rule": "c", "output": "r/c", "seconds": 20.0}
    monkeypatch.setattr(D, "git_commit", lambda: "abc")
    out = D.summary("tiny", 2, [log], [40.0], True, {})
    assert out["critical_path_seconds"] == 31.0 and len(out["critical_path"]) == 3
    assert D.critical_path([]) == (0.0, [])


def test_the_summary_is_refreshed_from_the_records_without_rebuilding_the_tables(D, monkeypatch, tmp_path):
    """Through Snakemake, a `--summarize` with no results/ would first rebuild the whole DAG."""
    import subprocess

    calls = []
    monkeypatch.setattr(D, "ROOT", tmp_path)
    monkeypatch.setattr(D.subprocess, "run", lambda cmd, **kw: calls.append(cmd) or subprocess.CompletedProcess(cmd, 0))
    D.refresh_summary("tiny")
    assert calls == []                                          # no report to render from
    (tmp_path / "reports" / "tiny" / "tables").mkdir(parents=True)
    (tmp_path / "reports" / "tiny" / "tables" / "learning.csv").write_text("Model\n")
    (tmp_path / "benchmarks" / "results").mkdir(parents=True)
    (tmp_path / "benchmarks" / "results" / "foundation_tiny.json").write_text("{}")
    D.refresh_summary("tiny")
    cmd = calls[0]
    assert "snakemake" not in cmd and cmd[2:4] == ["socialnav_moe", "report-summary"]
    assert cmd[-2:] == ["--foundation", "benchmarks/results/foundation_tiny.json"] and "--dag" not in cmd
