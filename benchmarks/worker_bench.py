"""Job start-up with and without the workflow's fork server (``socialnav_moe/worker.py``).

    python benchmarks/worker_bench.py [--target table1] [--rounds 1] [--cores 2]

Copies the workflow twice (``socialnav_moe.checkout``) and runs the smoke profile's ``--target``
from an empty ``results/`` in each: one copy with ``SOCIALNAV_NO_WORKER=1`` (every job imports
torch, transformers and trl itself), the other with the worker, alternating, ``--rounds``
times. Per run: Snakemake's elapsed time, the jobs, the jobs the worker ran (its log), and the
start-up seconds the stages' ``timing`` lines report (process start to the stage's first
phase), summed. Then whether both copies' weights (``*.safetensors``) and data files are byte
for byte the same. Writes ``benchmarks/results/worker.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from dag_bench import elapsed_seconds, parse_jobs, stage_timings

from socialnav_moe.checkout import copy_workflow

ROOT = Path(__file__).resolve().parents[1]


def run(tree: Path, target: str, cores: int, worker: bool) -> dict:
    for path in ("results", ".snakemake"):
        shutil.rmtree(tree / path, ignore_errors=True)
    env = {k: v for k, v in os.environ.items() if k not in ("SOCIALNAV_WORKER", "SOCIALNAV_NO_WORKER")}
    if not worker:
        env["SOCIALNAV_NO_WORKER"] = "1"
    res = subprocess.run([sys.executable, "-m", "snakemake", "--cores", str(cores), "--config",
                          "profile=smoke", "--", target], cwd=tree, env=env, capture_output=True,
                         text=True)
    if res.returncode:
        raise SystemExit(f"{tree}: snakemake failed\n{res.stderr[-3000:]}")
    log = tree / ".snakemake/log/socialnav-worker.log"
    served = log.read_text().count("worker: job ") if log.exists() else 0
    starts = [t.get("start", 0.0) for ts in stage_timings(tree / "results").values() for t in ts]
    return {"worker": worker, "wall_s": round(elapsed_seconds(res.stderr), 1),
            "jobs": len(parse_jobs(res.stderr)), "jobs_in_worker": served,
            "stages_timed": len(starts), "startup_s_sum": round(sum(starts), 1)}


def same_files(a: Path, b: Path) -> dict:
    names = sorted(p.relative_to(a) for p in (a / "results").rglob("*")
                   if p.is_file() and (p.suffix == ".safetensors" or "/data/" in str(p)))
    differ = [str(n) for n in names if (a / n).read_bytes() != (b / n).read_bytes()]
    return {"files_compared": len(names), "differ": differ}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--target", default="table1")
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--cores", type=int, default=2)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        trees = {w: Path(tmp) / ("with" if w else "without") for w in (False, True)}
        for tree in trees.values():
            tree.mkdir()
            copy_workflow(ROOT, tree)
        runs = []
        for r in range(args.rounds):
            for w in ((False, True) if r % 2 == 0 else (True, False)):
                runs.append(run(trees[w], args.target, args.cores, w))
                print(json.dumps(runs[-1]), file=sys.stderr)
        same = same_files(trees[False], trees[True])
    mean = {w: sum(r["wall_s"] for r in runs if r["worker"] == w) / args.rounds for w in (False, True)}
    out = {"target": args.target, "profile": "smoke", "cores": args.cores, "rounds": args.rounds,
           "cpu_count": os.cpu_count(), "runs": runs,
           "wall_s_mean": {"without_worker": round(mean[False], 1), "with_worker": round(mean[True], 1)},
           "speedup": round(mean[False] / mean[True], 2), **same}
    path = ROOT / "benchmarks/results/worker.json"
    path.write_text(json.dumps(out, indent=1) + "\n")
    print(f"{args.target}: {mean[False]:.0f} s without the worker, {mean[True]:.0f} s with it "
          f"(x{out['speedup']}); {len(same['differ'])} of {same['files_compared']} files differ -> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
