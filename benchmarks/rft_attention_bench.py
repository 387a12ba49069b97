"""Does the CPU's unpadded attention speed up or slow down RFT? The RFT stage run for a few
steps two ways: as the stage runs on a CPU (``model.attention.unpadded_sdpa`` inside
``trainer.train()``: the rollouts' generation, their log-probability forwards and the update),
and with the decoder's own SDPA throughout.

    python benchmarks/rft_attention_bench.py --init RUN/sft/model --data results/tiny/data/augmented \
        [--method gspo --reward ssr --steps 48 --rounds 2] [--out benchmarks/results/rft_attention.json]

Each run is a fresh process of the ``rft`` subcommand (``--max-steps``), the two ways in turn for
``--rounds`` rounds, so that a machine that other work slows slows both alike. Each run's
``timing rft:`` line gives its parts (generation, reward, rollout forwards, update, ...); the
JSON holds every run's parts, the median per way and part, and the reward after training of
each run (``rft.json``), which differs between the ways only where float rounding changed a
sampled token.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from dag_bench import TIMING, timing_phases

from socialnav_moe.io import write_json

ROOT = Path(__file__).resolve().parents[1]

WAYS = ("unpadded", "sdpa")


def parse_timing(stderr: str) -> dict[str, float]:
    """The parts of the last ``timing rft: part 1.0s, ...`` line of a run's stderr."""
    found = [m.group(2) for line in stderr.splitlines() if (m := TIMING.match(line)) and m.group(1) == "rft"]
    if not found:
        raise ValueError("no 'timing rft:' line in the run's output")
    return timing_phases(found[-1])


def medians(runs: list[dict]) -> dict[str, dict[str, float]]:
    """Per way, the median seconds of each part over that way's runs."""
    out: dict[str, dict[str, float]] = {}
    for way in dict.fromkeys(r["way"] for r in runs):
        mine = [r["timing"] for r in runs if r["way"] == way]
        out[way] = {p: statistics.median(t[p] for t in mine if p in t) for p in mine[0]}
    return out


def child(way: str, rft_args: list[str]) -> int:
    """One run of the ``rft`` subcommand; with ``sdpa``, the unpadded attention switched off."""
    from socialnav_moe import cli
    from socialnav_moe.model import attention

    if way == "sdpa":
        base = attention.unpadded_attention
        attention.unpadded_attention = lambda model, enabled=True: base(model, enabled=False)
    return cli.main(rft_args)


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--init", required=True, help="SFT model folder")
    ap.add_argument("--data", required=True, help="dataset folder (train.jsonl, images/)")
    ap.add_argument("--config", default=str(ROOT / "config.yaml"))
    ap.add_argument("--profile", default="tiny")
    ap.add_argument("--method", default="gspo")
    ap.add_argument("--reward", default="ssr")
    ap.add_argument("--turns", default="multi")
    ap.add_argument("--steps", type=int, default=48)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/rft_attention.json")
    args = ap.parse_args(argv)
    runs = []
    with tempfile.TemporaryDirectory(prefix="rft_attention_") as tmp:
        env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{Path(tmp) / 'mlflow.db'}"}
        for r in range(args.rounds):
            for way in WAYS:
                out = Path(tmp) / f"{way}{r}"
                rft_args = ["rft", "--config", args.config, "--profile", args.profile, "--init", args.init,
                            "--data", args.data, "--turns", args.turns, "--method", args.method,
                            "--reward", args.reward, "--seed", "0", "--max-steps", str(args.steps),
                            "--out", str(out)]
                proc = subprocess.run([sys.executable, __file__, "--child", way, *rft_args], cwd=ROOT, env=env,
                                      capture_output=True, text=True)
                if proc.returncode != 0:
                    sys.stderr.write(proc.stderr[-3000:])
                    raise SystemExit(f"rft ({way}, round {r}) failed with status {proc.returncode}")
                doc = json.loads((out / "rft.json").read_text())
                runs.append({"way": way, "round": r, "timing": parse_timing(proc.stderr),
                             "steps": doc["steps"],
                             "reward_after": {k: v for k, v in doc["reward_after"].items() if k != "examples"}})
                print(f"round {r} {way}: {runs[-1]['timing']}", flush=True)
    result = {"init": args.init, "method": args.method, "reward": args.reward, "steps": args.steps,
              "threads": os.environ.get("OMP_NUM_THREADS"), "runs": runs, "median": medians(runs)}
    print(json.dumps(result["median"]))
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--child":
        raise SystemExit(child(sys.argv[2], sys.argv[3:]))
    main()
