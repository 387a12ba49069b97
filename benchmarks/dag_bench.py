"""The whole DAG: ``snakemake --cores 2 reports/all`` from a clean ``results/``, then a no-op rerun.

    python benchmarks/dag_bench.py [--profile tiny] [--cores 2] [--keep] [--prioritize FILE ...]
    python benchmarks/dag_bench.py --summarize FIRST.log [LATER.log ...]   # a run that was resumed
    python benchmarks/dag_bench.py --foundation [--summarize LOG ...]      # `make foundation`

``--foundation`` measures the shipped foundation rebuilt from scratch instead (``make
foundation``: ``--forceall``, ``shipped_foundation=false``, the target
``foundation/<profile>/manifest.json``; nothing is removed first) and writes
``foundation_<profile>.json`` / ``.log``; the summary sets it beside a run that took the
foundation shipped. A job that ran again in a later part (a forced rerun) counts once: its last run.

Removes ``results/<profile>``, ``reports/<profile>/index.html``, ``reports/all`` and the MLflow
store unless ``--keep``, runs the target (Snakemake's output streams into
``benchmarks/results/dag_<profile>.log``), then reruns it (which must have nothing to do). Each job's
own ``timing <stage>: ...`` line (written by every training and evaluation stage into its log)
gives its start-up / data / steps split; Snakemake's per-job start and end lines give the wall
time of each job. Writes ``benchmarks/results/dag_<profile>.json`` and prints a summary:
wall time in all, per rule (jobs, summed job seconds, summed start-up seconds), the foundation
stages (built once: data, tokenizer, towers, language models, Step I) vs the per-seed stages, the
critical path (the chain of dependent jobs with the most seconds: the wall time with a core for
every job that can run, read from each job's input and output files) and the no-op rerun.

``--summarize`` runs nothing: it reads the Snakemake output of a run that stopped and of the
``--keep`` runs that finished it, adds their jobs and their ``Elapsed time`` and writes the same
JSON with ``"parts"``: each part's wall time and jobs (the no-op rerun's figures are kept from the
``dag_<profile>.json`` of the last part). A part that was killed has no ``Elapsed time``: its wall
time is the span of its job stamps, and it is marked ``"stopped": true``. ``--commit`` names the
code the parts ran. ``"clean"`` is then not taken on trust: a forced dry run of ``reports/all``
lists every job of the DAG, and the run is clean when the parts together finished each of them
once, so that nothing was kept from before the first part (``"resumed": true`` says it had
parts). A ``--keep`` run writes its output to ``dag_<profile>.part<N>.log`` (the first free
N >= 2), so the log of the part before it stays; it first unlocks the working directory (a killed
part leaves Snakemake's lock) and reruns the jobs that part left incomplete (``--rerun-incomplete``).
"""

from __future__ import annotations

import argparse
import collections
import json
import re
import shutil
import subprocess
import sys
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# Built once, whatever the seeds: the data, the towers, the language models and Step I
FOUNDATION = {"synth", "import_snei", "augment", "tokenizer", "pretrain_vision", "pretrain_lm",
              "probe_lm", "align", "evaluate_align"}
JOB_STATS = re.compile(r"^Job stats:\n\s*job\s+count\n\s*-+\s+-+\n(.*?)^\s*total\s+\d+", re.M | re.S)
STAMP = re.compile(r"^\[(\w{3} \w{3} +\d+ [\d:]+ \d{4})\]$")
TIMING = re.compile(r"^timing (\S+): (.*)$")


def stamp_seconds(line: str) -> float | None:
    """The time of one of Snakemake's ``[Wed Dec 16 20:00:00 2026]`` lines, else None."""
    m = STAMP.match(line.strip())
    return datetime.strptime(m.group(1), "%a %b %d %H:%M:%S %Y").timestamp() if m else None


def _files(block: list[str], key: str) -> list[str]:
    """The comma-separated paths of a job block's ``input:`` or ``output:`` line."""
    line = next((l.strip() for l in block if l.strip().startswith(key + ":")), None)
    return [f.strip() for f in line.split(":", 1)[1].split(",") if f.strip()] if line else []


def parse_jobs(log: str) -> list[dict]:
    """Every finished job of Snakemake's log text: its rule, jobid, seconds (start to end
    stamp) and the files of its block (``inputs``, ``outputs``)."""
    jobs, started, stamp = [], {}, None
    lines = log.splitlines()
    for i, line in enumerate(lines):
        if (t := stamp_seconds(line)) is not None:
            stamp = t
            continue
        s = line.strip()
        if s.startswith(("rule ", "localrule ")) and s.endswith(":"):
            rule, block = s.split()[1].rstrip(":"), lines[i + 1:i + 12]
            jobid = next((l.split(":")[1].strip() for l in block if l.strip().startswith("jobid:")), None)
            started[jobid] = (rule, stamp, _files(block, "input"), _files(block, "output"))
        elif s.startswith("Finished jobid:"):
            jobid = s.split(":")[1].split()[0]
            if jobid in started:
                rule, t0, inputs, outputs = started.pop(jobid)
                jobs.append({"rule": rule, "jobid": jobid, "seconds": stamp - t0,
                             "inputs": inputs, "outputs": outputs})
    return jobs


def critical_path(jobs: list[dict]) -> tuple[float, list[dict]]:
    """The chain of dependent jobs with the most seconds, and its seconds: what the DAG would
    take with a core for every job that can run (each job as long as it took here). A job
    depends on the one whose output is, or holds, one of its inputs."""
    made = {out: k for k, j in enumerate(jobs) for out in j["outputs"]}

    def after(j: dict) -> set[int]:
        return {k for f in j["inputs"] for out, k in made.items() if f == out or f.startswith(out + "/")}

    best: dict[int, tuple[float, list[int]]] = {}

    def longest(k: int) -> tuple[float, list[int]]:
        if k not in best:
            before = max((longest(d) for d in after(jobs[k]) if d != k), default=(0.0, []))
            best[k] = (before[0] + jobs[k]["seconds"], [*before[1], k])
        return best[k]

    total, chain = max((longest(k) for k in range(len(jobs))), default=(0.0, []))
    return total, [{"rule": jobs[k]["rule"], "output": (jobs[k]["outputs"] or ["?"])[0],
                    "seconds": round(jobs[k]["seconds"], 1)} for k in chain]


def job_stats(text: str) -> dict[str, int]:
    """Jobs per rule of the first ``Job stats`` table in Snakemake's output (a run's plan, or a
    dry run's), empty when there is none."""
    m = JOB_STATS.search(text)
    if not m:
        return {}
    rows = (line.split() for line in m.group(1).splitlines() if line.strip())
    return {rule: int(count) for rule, count in rows}


def target(profile: str, foundation: bool) -> list[str]:
    """Snakemake's config and target of the measured run: ``reports/all``, or (``foundation``)
    the shipped foundation built from scratch, as ``make foundation`` does."""
    if foundation:
        return ["--config", f"profile={profile}", "shipped_foundation=false", "--",
                f"foundation/{profile}/manifest.json"]
    return ["--config", f"profile={profile}", "--", "reports/all"]


def full_dag(profile: str, foundation: bool = False) -> dict[str, int]:
    """Jobs per rule of the whole DAG of the target, from a forced dry run (``-n -F``)."""
    cmd = [sys.executable, "-m", "snakemake", "-n", "-F", "--cores", "1", *target(profile, foundation)]
    res = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    stats = job_stats(res.stdout + res.stderr)
    if res.returncode != 0 or not stats:
        raise SystemExit(f"the dry run of {cmd[-1]} failed:\n{(res.stdout + res.stderr)[-2000:]}")
    return stats


def last_runs(jobs: list[dict]) -> list[dict]:
    """Each job once: a job that ran again later (the same rule and outputs) counts as its last run."""
    last = {(j["rule"], tuple(j["outputs"]) or (j["jobid"],)): j for j in jobs}
    return list(last.values())


def every_job_ran(jobs: list[dict], dag: dict[str, int]) -> bool:
    """Whether ``jobs`` (:func:`parse_jobs` of every part) finished each job of ``dag`` once."""
    return collections.Counter(j["rule"] for j in jobs) == collections.Counter(dag)


def timing_phases(text: str) -> dict[str, float]:
    """The phases of one ``timing <stage>:`` line's ``phase Xs, ...`` part, in seconds."""
    phases = dict(p.strip().rsplit(" ", 1) for p in text.split(","))
    return {k: float(v.rstrip("s")) for k, v in phases.items()}


def stage_timings(results: Path) -> dict[str, list[dict]]:
    """Every ``timing <stage>: phase Xs, ...`` line under ``results`` (the jobs' logs)."""
    out = collections.defaultdict(list)
    for log in results.rglob("*.log"):
        for line in log.read_text(errors="replace").splitlines():
            m = TIMING.match(line)
            if m:
                out[m.group(1)].append(timing_phases(m.group(2)))
    return out


ELAPSED = re.compile(r"^Elapsed time: (?:(\d+) days?, )?(\d+):(\d+):([\d.]+)", re.M)


def elapsed_seconds(log: str) -> float:
    """Snakemake's own ``Elapsed time`` of one run, from its output."""
    m = ELAPSED.findall(log)
    if not m:
        raise SystemExit("no 'Elapsed time' line in the log")
    d, h, mi, sec = m[-1]
    return int(d or 0) * 86400 + int(h) * 3600 + int(mi) * 60 + float(sec)


def part_seconds(log: str) -> tuple[float, bool]:
    """``(wall seconds, stopped)`` of one part: Snakemake's ``Elapsed time``; for a run that was
    stopped (killed: no such line), the span of its logged job stamps, a lower bound (the jobs
    still running when it stopped are lost, and so is their time after the last stamp)."""
    if ELAPSED.search(log):
        return elapsed_seconds(log), False
    stamps = [t for t in map(stamp_seconds, log.splitlines()) if t is not None]
    if not stamps:
        raise SystemExit("no 'Elapsed time' line and no job stamps in the log")
    return max(stamps) - min(stamps), True


def summary(profile: str, cores: int, logs: list[str], walls: list[float], clean: bool,
            noop: dict, commit: str | None = None, stopped: list[bool] | None = None) -> dict:
    """The JSON of :func:`main` from the Snakemake output of one run or of its parts; ``commit``:
    the code measured (default: HEAD now); ``stopped``: per part, whether it was killed."""
    jobs = last_runs([j for log in logs for j in parse_jobs(log)])
    path_seconds, path = critical_path(jobs)
    per_rule = collections.defaultdict(lambda: {"jobs": 0, "job_seconds": 0.0})
    for j in jobs:
        per_rule[j["rule"]]["jobs"] += 1
        per_rule[j["rule"]]["job_seconds"] += j["seconds"]
    timings = stage_timings(ROOT / "results" / profile)   # "evaluate" covers every evaluate_* rule
    found = sum(v["job_seconds"] for k, v in per_rule.items() if k in FOUNDATION)
    rest = sum(v["job_seconds"] for k, v in per_rule.items() if k not in FOUNDATION)
    out = {
        "profile": profile, "cores": cores, "wall_seconds": round(sum(walls), 1),
        # clean: every job of the DAG, the foundation included, ran in this measurement
        # (results/<profile>, the report's target and the MLflow store were removed first; for a
        # resumed run: the parts together finished every job of the DAG's forced dry run)
        "clean": clean, "git_commit": commit or git_commit(), **noop,
        "jobs": len(jobs), "foundation_job_seconds": round(found, 1),
        "per_seed_and_report_job_seconds": round(rest, 1),
        # the longest chain of dependent jobs (their seconds here, beside other jobs): the wall
        # time with as many cores as jobs that can run at once
        "critical_path_seconds": round(path_seconds, 1), "critical_path": path,
        "per_rule": {k: {**v, "job_seconds": round(v["job_seconds"], 1)}
                     for k, v in sorted(per_rule.items())},
        "stage_timing_means": {s: {k: round(sum(r.get(k, 0) for r in rows) / len(rows), 1)
                                   for k in rows[0]} for s, rows in timings.items()},
        "startup_seconds": {s: round(sum(r.get("start", 0.0) for r in rows), 1)
                            for s, rows in timings.items()},
        "date": datetime.now().strftime("%Y-%m-%d %H:%M"),
    }
    if len(logs) > 1:
        out["resumed"] = True
        out["parts"] = [{"wall_seconds": round(w, 1), "jobs": len(parse_jobs(log)),
                         **({"stopped": True} if halted else {})}
                        for log, w, halted in zip(logs, walls, stopped or [False] * len(logs))]
    return out


def part_log(name: str, keep: bool) -> Path:
    """Where Snakemake's output goes: ``<name>.log`` (``dag_<profile>``, ``foundation_<profile>``);
    for a ``--keep`` run where that log exists (the part before it), ``<name>.part<N>.log``, N >= 2
    the first free."""
    base = ROOT / "benchmarks" / "results" / f"{name}.log"
    if not keep or not base.exists():
        return base
    return next(p for n in range(2, 1000)
                if not (p := base.with_name(f"{name}.part{n}.log")).exists())


def write(name: str, result: dict) -> None:
    out = ROOT / "benchmarks" / "results" / f"{name}.json"
    out.write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps({k: v for k, v in result.items() if k != "per_rule"}, indent=2))
    for rule, v in result["per_rule"].items():
        print(f"  {rule:18s} {v['jobs']:3d} jobs {v['job_seconds']:8.1f} s")


def refresh_summary(profile: str) -> None:
    """Re-render ``reports/<profile>/summary.md`` with the records there are (its time section),
    where the run's report is there to render it from. The report rule's subcommand is called
    itself: through Snakemake, a ``--summarize`` with no ``results/`` here would first rebuild
    every table the summary depends on."""
    if not (ROOT / "reports" / profile / "tables" / "learning.csv").is_file():
        print(f"no reports/{profile}/tables: summary.md not rendered", file=sys.stderr)
        return
    records = [a for flag, name in (("--dag", "dag"), ("--foundation", "foundation"))
               if (ROOT / (path := f"benchmarks/results/{name}_{profile}.json")).is_file() for a in (flag, path)]
    subprocess.run([sys.executable, "-m", "socialnav_moe", "report-summary", "--config", "config.yaml",
                    "--profile", profile, "--out", f"reports/{profile}", *records],
                   cwd=ROOT, check=True, capture_output=True, text=True)


def git_commit() -> str:
    """HEAD, with -dirty when tracked files differ (what the measured code was)."""
    from socialnav_moe import tracking

    return tracking.git_commit()


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="tiny")
    ap.add_argument("--cores", type=int, default=2)
    ap.add_argument("--keep", action="store_true", help="do not clean results/ first")
    ap.add_argument("--prioritize", nargs="+", default=[], metavar="FILE",
                    help="targets (and their inputs) to build first (Snakemake's --prioritize)")
    ap.add_argument("--summarize", nargs="+", default=None, metavar="LOG",
                    help="run nothing: combine the Snakemake output of a stopped run and its --keep parts")
    ap.add_argument("--commit", default=None,
                    help="with --summarize: the commit the parts ran (default: HEAD here)")
    ap.add_argument("--foundation", action="store_true",
                    help="measure `make foundation` (the foundation from scratch), not reports/all")
    args = ap.parse_args()
    results = ROOT / "results" / args.profile
    name = f"{'foundation' if args.foundation else 'dag'}_{args.profile}"
    if args.summarize:
        logs = [Path(p).read_text(errors="replace") for p in args.summarize]
        last = ROOT / "benchmarks" / "results" / f"{name}.json"
        noop = {k: v for k, v in (json.loads(last.read_text()) if last.is_file() else {}).items()
                if k.startswith("noop_")}
        walls, stopped = zip(*map(part_seconds, logs))
        jobs = [j for log in logs for j in parse_jobs(log)]
        clean = every_job_ran(last_runs(jobs) if args.foundation else jobs, full_dag(args.profile, args.foundation))
        write(name, summary(args.profile, args.cores, logs, list(walls), clean, noop,
                            args.commit, list(stopped)))
        refresh_summary(args.profile)
        return 0
    if not args.keep and not args.foundation:   # the foundation's run is --forceall
        # reports/all too: Snakemake does not rebuild an existing target for missing inputs
        for path in (results, ROOT / "reports" / args.profile / "index.html", ROOT / "reports" / "all"):
            shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
        (ROOT / "results" / "mlflow.db").unlink(missing_ok=True)
    commit = git_commit()   # before the run: the report it writes is tracked and would read -dirty
    snake = [sys.executable, "-m", "snakemake"]
    if args.keep:
        # the part before was killed: its lock stays, and the jobs it had running are incomplete
        subprocess.run([*snake, "--config", f"profile={args.profile}", "--unlock"], cwd=ROOT,
                       capture_output=True, text=True, check=True)
    cmd = [*snake, "--cores", str(args.cores)] + (["--rerun-incomplete"] if args.keep else []) + (
        ["--prioritize", *args.prioritize] if args.prioritize else [])
    forced = ["--forceall"] if args.foundation and not args.keep else []
    goal = target(args.profile, args.foundation)
    # Snakemake's output goes to the log as it runs: a run that is stopped keeps its log, the
    # first part of a later --summarize
    log = part_log(name, args.keep)
    log.parent.mkdir(parents=True, exist_ok=True)
    print(f"dag_bench: Snakemake's output goes to {log.relative_to(ROOT)} (tail -f it)", file=sys.stderr)
    t0 = time.perf_counter()
    with open(log, "w", encoding="utf-8") as fh:
        res = subprocess.run([*cmd, *forced, *goal], cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT, text=True)
    wall = time.perf_counter() - t0
    text = log.read_text(errors="replace")
    if res.returncode != 0:
        print(text[-3000:], file=sys.stderr)
        return res.returncode
    t1 = time.perf_counter()
    noop = subprocess.run([*cmd, *goal], cwd=ROOT, capture_output=True, text=True)
    noop_wall = time.perf_counter() - t1
    write(name, summary(args.profile, args.cores, [text], [wall], not args.keep,
                        {"noop_rerun_seconds": round(noop_wall, 1),
                         "noop_nothing_to_do": "Nothing to be done" in noop.stdout + noop.stderr},
                        commit))
    refresh_summary(args.profile)
    return 0


if __name__ == "__main__":
    sys.exit(main())
