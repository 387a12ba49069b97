"""Evaluation timing: predict + score of one recipe, as the workflow runs it.

    python benchmarks/eval_bench.py [--model MODEL_DIR] [--data DATASET] [--out FILE]

Runs ``python -m socialnav_moe evaluate`` as its own process (so the time counts the process
start, imports, model and metric-model loading) on the held-out scenes (``val.jsonl`` where the
data set has one: a benchmark reads no test scene), twice: with the
key/value cache reused across turns (the default) and with ``--no-cache`` (the whole context
re-encoded every turn). ``OMP_NUM_THREADS=1`` unless set, as the workflow runs two jobs side by
side on two cores. Reports the wall and CPU seconds of each process, its phase split (the
``timing evaluate:`` line), the action-turn FPS of each (metrics.json), whether both give the
same answers, and the machine's load; writes them to ``benchmarks/results/eval.json``.
The budget is 20 s for the default run. CPU seconds are printed beside wall seconds: on a shared
machine wall time includes waiting.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODEL = "results/tiny/phi-siglip/frozen-multi-augmented/seed0/sft/gspo-ssr/moe-e4k1/model"
DATA = "results/tiny/data/original"
RECIPE = "phi-siglip/frozen-multi-augmented/gspo-ssr/moe-e4k1"
BUDGET_S = 20.0


def evaluate(model: str, data: str, out: Path, *extra: str) -> dict:
    """One ``evaluate`` process: wall and CPU seconds, phase split, its metrics."""
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    from socialnav_moe.data.records import held_out_split

    cmd = [sys.executable, "-m", "socialnav_moe", "evaluate", "--model", model, "--data", data,
           "--split", held_out_split(data), "--recipe", RECIPE, "--seed", "0", "--out", str(out), *extra]
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        sys.exit(f"evaluate failed ({proc.returncode}):\n{proc.stderr[-2000:]}")
    line = next((x for x in proc.stderr.splitlines() if x.startswith("timing evaluate:")), "")
    phases = {k: float(v) for k, v in re.findall(r"(\w+) ([\d.]+)s", line)}
    metrics = json.loads((out / "metrics.json").read_text())
    return {"wall_s": round(wall, 2),
            "cpu_s": round(after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime, 2),
            "phases_s": phases, "fps": metrics["fps"], "seconds_mean": metrics["seconds_mean"],
            "threads": int(env["OMP_NUM_THREADS"]), "metrics": metrics}


def answers(path: Path) -> list[list[str]]:
    rows = [json.loads(x) for x in path.read_text().splitlines()]
    return [[t["answer"] for t in r["turns"]] for r in rows]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=MODEL)
    ap.add_argument("--data", default=DATA)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "eval.json"))
    args = ap.parse_args()
    load_before = os.getloadavg()
    with tempfile.TemporaryDirectory(prefix="eval-bench-") as tmp:
        cached = evaluate(args.model, args.data, Path(tmp) / "cache")
        scratch = evaluate(args.model, args.data, Path(tmp) / "no-cache", "--no-cache")
        same = answers(Path(tmp) / "cache" / "predictions.jsonl") == \
            answers(Path(tmp) / "no-cache" / "predictions.jsonl")
    m = cached.pop("metrics")
    scratch.pop("metrics")
    result = {
        "model": args.model, "data": args.data, "n": m["n"], "budget_s": BUDGET_S,
        "evaluate_wall_s": cached["wall_s"], "within_budget": cached["wall_s"] < BUDGET_S,
        "fps_cache": cached["fps"], "fps_no_cache": scratch["fps"],
        "fps_speedup": cached["fps"] / scratch["fps"], "same_answers": same,
        "cache": cached, "no_cache": scratch,
        "hardware": {**m["system"]["hardware"], "machine": platform.machine(),
                     "loadavg_before": [round(x, 2) for x in load_before],
                     "loadavg_after": [round(x, 2) for x in os.getloadavg()]},
        "metrics": {k: m[k] for k in ("action_accuracy", "bertscore_f1", "sbert_cos", "sms",
                                      "params_total", "params_active")},
    }
    print(f"evaluate (predict + score, {m['n']} images, process start included): "
          f"{cached['wall_s']:.1f} s wall, {cached['cpu_s']:.1f} s CPU "
          f"(budget {BUDGET_S:.0f} s: {'ok' if result['within_budget'] else 'OVER'}); phases {cached['phases_s']}")
    print(f"--no-cache: {scratch['wall_s']:.1f} s wall, {scratch['cpu_s']:.1f} s CPU; phases {scratch['phases_s']}")
    print(f"action-turn FPS: {cached['fps']:.1f} with cache reuse, {scratch['fps']:.1f} without "
          f"(x{result['fps_speedup']:.2f}); same answers: {same}; {cached['threads']} thread(s), "
          f"load {load_before[0]:.1f} before")
    from socialnav_moe.io import write_json

    write_json(args.out, result)
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
