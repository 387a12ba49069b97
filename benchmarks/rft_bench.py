
"""RFT timings: the SSR reward of one group, and whole RFT runs with their time split.

    python benchmarks/rft_bench.py --profile tiny --init SFT_MODEL --data DATASET \
        [--runs gspo-ssr,grpo-ssr,gspo-hard,gspo-char,dpo] [--out DIR] [--ssr-only]

1. SSR (eq. 10) of a group of G = 8 answers against one reference, after warm-up, one thread:
   the cached scorer of ``train/rft/stage.py`` (fresh answers every group, the reference embedded once
   as in a GRPO group) and the plain BERTScore scorer (8 + 8 texts). Median wall and CPU ms.
2. Each run of ``--runs`` as its own process (``python -m socialnav_moe rft``, so the
   time counts the process start), ``OMP_NUM_THREADS=1`` unless set: wall time of the
   process, and from its ``rft.json`` the wall / CPU split (start-up, data, the before/after
   evaluation, generation, reward, other rollout forwards, update, trainer set-up, save), the
   per-step split and the mean reward before -> after on the training prompts.

CPU seconds are printed beside wall seconds: on a shared machine wall time includes waiting.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

from socialnav_moe.data.records import load_split
from socialnav_moe.settings import profile_settings
from socialnav_moe.train.rft.adapters import CachedScorer

ROOT = Path(__file__).resolve().parents[1]


def ssr_bench(profile: str, data: str, config_file: str, groups: int = 20, g: int = 8) -> dict:
    import torch

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS") or 1))
    from socialnav_moe import config
    from socialnav_moe.data import snei
    from socialnav_moe.scoring.bertscore import get_scorer

    cfg = config.load(config_file)
    ps = profile_settings(cfg, profile)
    m = ps.metrics
    records = load_split(data, "train", ps.action_regex)
    answers = [snei.action_turn(r)[1] for r in records]
    need = (groups + 3) * (g + 1)
    answers = (answers * (need // len(answers) + 1))[:need]
    # distinct texts per group, so that the cache never answers for a candidate
    cands = [[f"{a} ({i}.{j})" for j, a in enumerate(answers[i * (g + 1):i * (g + 1) + g])]
             for i in range(groups + 3)]
    refs = [answers[i * (g + 1) + g] for i in range(groups + 3)]
    plain = get_scorer(m.ssr_model, m.ssr_layers)
    cached = CachedScorer(plain)
    out = {}
    for name, scorer in (("cached", cached), ("plain", plain)):
        for i in range(3):  # warm-up
            scorer.score(cands[i], [refs[i]] * g)
        walls, cpus = [], []
        for i in range(3, groups + 3):
            if name == "cached":
                cached.embed([refs[i]])  # the reference: embedded once per group (prompt)
            w, c = time.perf_counter(), time.process_time()
            scorer.score(cands[i], [refs[i]] * g)
            walls.append(time.perf_counter() - w)
            cpus.append(time.process_time() - c)
        out[name] = {"wall_ms": round(1e3 * statistics.median(walls), 1),
                     "cpu_ms": round(1e3 * statistics.median(cpus), 1)}
    out["model"], out["layers"], out["group"] = m.ssr_model, m.ssr_layers, g
    return out


def run_one(slug: str, args) -> dict:
    method, _, reward = slug.partition("-")
    out = Path(args.out) / slug
    cmd = [sys.executable, "-m", "socialnav_moe", "rft", "--config", args.config, "--profile",
           args.profile, "--init", args.init, "--data", args.data, "--turns", args.turns,
           "--method", method, "--seed", str(args.seed), "--out", str(out), "--recipe", f"bench/{slug}"]
    if reward:
        cmd += ["--reward", reward]
    if args.max_steps:
        cmd += ["--max-steps", str(args.max_steps)]
    env = {**os.environ, "OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")}
    t0 = time.time()
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.time() - t0
    if proc.returncode != 0:
        raise SystemExit(f"{slug} failed:\n{proc.stderr[-3000:]}")
    report = json.loads((out / "rft.json").read_text())
    report["process_wall_s"] = round(wall, 1)
    return report


def _fmt(d: dict) -> str:
    return ", ".join(f"{k} {v:.2f}" for k, v in d.items())


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--config", default=str(ROOT / "config.yaml"))
    p.add_argument("--profile", default="tiny")
    p.add_argument("--init", help="SFT model folder")
    p.add_argument("--data", required=True, help="dataset folder")
    p.add_argument("--turns", default="multi", choices=["multi", "single"])
    p.add_argument("--runs", default="gspo-ssr,grpo-ssr,gspo-hard,gspo-char,dpo")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--out", default="/tmp/rft-bench")
    p.add_argument("--ssr-only", action="store_true")
    args = p.parse_args()

    ssr = ssr_bench(args.profile, args.data, args.config)
    print(f"SSR, group of {ssr['group']} vs one reference ({ssr['model']}, layer {ssr['layers']}, "
          f"1 thread, median of 20 after warm-up): cached {ssr['cached']['wall_ms']} ms wall / "
          f"{ssr['cached']['cpu_ms']} ms CPU; plain {ssr['plain']['wall_ms']} ms wall / "
          f"{ssr['plain']['cpu_ms']} ms CPU")
    if args.ssr_only:
        return 0
    if not args.init:
        p.error("--init is needed for the RFT runs")
    summary = {"ssr": ssr, "runs": {}}
    for slug in [s for s in args.runs.split(",") if s]:
        r = run_one(slug, args)
        key = r["reward"] or "ssr"
        b, a = r["reward_before"], r["reward_after"]
        print(f"\n{slug}: {r['prompts']} prompts, {r['steps']} steps, process {r['process_wall_s']} s wall, "
              f"{r['cpu_seconds']['total']} s CPU")
        print(f"  wall s: {_fmt(r['seconds'])}")
        print(f"  CPU s:  {_fmt(r['cpu_seconds'])}")
        if "seconds_per_step" in r:
            print(f"  per step wall: {_fmt(r['seconds_per_step'])}")
            print(f"  per step CPU:  {_fmt(r['cpu_seconds_per_step'])}")
        print("  mean reward before -> after (greedy): "
              + ", ".join(f"{k} {b['greedy'][k]:.3f} -> {a['greedy'][k]:.3f}" for k in b["greedy"]))
        if "sampled" in b:
            print(f"  mean {key} reward before -> after ({b['sampled_n']} samples/prompt, T="
                  f"{r['settings']['temperature']}): {b['sampled'][key]:.3f} -> {a['sampled'][key]:.3f}")
        if "dpo_pairs" in r:
            print(f"  DPO pairs: {r['dpo_pairs']}")
        summary["runs"][slug] = {k: r[k] for k in ("prompts", "steps", "process_wall_s", "seconds",
                                                   "cpu_seconds", "reward_before", "reward_after")
                                 if k in r}
    Path(args.out).mkdir(parents=True, exist_ok=True)
    (Path(args.out) / "summary.json").write_text(json.dumps(summary, indent=2, sort_keys=True) + "\n")
    print(f"\nsummary -> {Path(args.out) / 'summary.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
