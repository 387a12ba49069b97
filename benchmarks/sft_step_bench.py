
"""One SFT step (forward + backward) of a model on one batch of dialogues: the loss from the
model's own logits (what the stages use on a CPU) against TRL's fused, chunked LM head.

    python benchmarks/sft_step_bench.py --model results/tiny/phi-siglip/align/model \
        --data results/tiny/data/augmented [--batch 16 --repeats 5 --threads 1]

Prints one JSON line (median seconds per step of each path) and writes it to --out.
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from socialnav_moe.data.records import load_split
from socialnav_moe.train.rows import dialogue_rows, to_dataset
from socialnav_moe.train.trainer import plain_causal_lm_loss, trainer_class, training_args


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--profile", default="tiny")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="benchmarks/results/sft_step.json")
    args = ap.parse_args()

    import torch

    from socialnav_moe import config
    from socialnav_moe.model.io import load
    from socialnav_moe.train import common

    torch.set_num_threads(args.threads)
    cfg = config.load("config.yaml")
    model, processor = load(args.model)
    records = load_split(args.data, "train", cfg)[: args.batch]
    rows = dialogue_rows(records, Path(args.data) / "images", "multi")
    dataset = to_dataset(rows)
    settings = common.stage_settings(cfg, args.profile, "sft")
    with tempfile.TemporaryDirectory() as work:
        trainer = trainer_class()(
            model=model, args=training_args(settings, 0, work, max_steps=1),
            train_dataset=dataset, processing_class=processor)
        batch = trainer.data_collator([dataset[i] for i in range(len(rows))])
        model.train()
        paths = {"plain": lambda: plain_causal_lm_loss(trainer, model, dict(batch)),
                 "trl_fused": lambda: super(type(trainer), trainer).compute_loss(model, dict(batch))}
        seconds = {}
        for name, step in paths.items():
            times = []
            for _ in range(args.repeats + 1):  # the first is a warm-up
                model.zero_grad(set_to_none=True)
                t0 = time.perf_counter()
                step().backward()
                times.append(time.perf_counter() - t0)
            seconds[name] = round(statistics.median(times[1:]), 4)
    result = {"model": args.model, "batch": len(rows), "tokens": list(batch["input_ids"].shape),
              "threads": args.threads, "seconds_per_step": seconds}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
