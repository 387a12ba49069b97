"""One language-model pretraining step (forward + backward + AdamW) of the tiny Phi on random
batches of the corpus dialogues, three ways: SDPA with Phi-2's five-op ``gelu_new`` (the stages
until this bench), SDPA with the fused ``gelu_pytorch_tanh`` (model.build's Phi today), and
the fused GELU with the unpadded attention of ``model.attention`` (what the stages run on a CPU).

    python benchmarks/attention_bench.py --corpus results/tiny/data/pretrain \
        --tokenizer results/tiny/tokenizer [--batch 32 --steps 12 --out benchmarks/results/attention.json]

The three ways run interleaved on the same batches (one step each, in turn), so a machine
that other work slows slows them alike; prints one JSON line (median seconds per step, the
batches' padding share, and the largest loss difference between the ways) and writes it to --out.
"""

from __future__ import annotations

import argparse
import json
import random
import statistics
import time
from pathlib import Path

WAYS = ("sdpa_gelu_new", "sdpa_fused_gelu", "unpadded_fused_gelu")


def batches(tokenizer, rows: list[dict], batch: int, steps: int, seed: int = 0):
    """``steps`` random batches of ``batch`` dialogues, right-padded (chat template, as TRL's)."""
    rng = random.Random(seed)
    for _ in range(steps):
        chosen = rng.sample(rows, batch)
        enc = tokenizer.apply_chat_template([r["messages"] for r in chosen], tokenize=True, padding=True,
                                            return_dict=True, return_tensors="pt")
        yield {"input_ids": enc["input_ids"], "attention_mask": enc["attention_mask"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--corpus", required=True)
    ap.add_argument("--tokenizer", required=True)
    ap.add_argument("--config", default="config.yaml")
    ap.add_argument("--profile", default="tiny", help="whose model.text sizes")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)

    import torch
    import yaml
    from transformers import AutoTokenizer

    from socialnav_moe.model.attention import unpadded_attention
    from socialnav_moe.model.build import build_lm
    from socialnav_moe.settings import profile_settings
    from socialnav_moe.train.rows import corpus_dialogue_rows

    torch.set_num_threads(1)
    sizes = profile_settings(yaml.safe_load(Path(args.config).read_text()), args.profile).model.sizes()
    tokenizer = AutoTokenizer.from_pretrained(args.tokenizer)
    rows = corpus_dialogue_rows(args.corpus, 4000)
    models = {}
    for way in WAYS:
        lm = build_lm("phi", sizes, tokenizer, seed=0).train()
        if way == "sdpa_gelu_new":
            from transformers.activations import ACT2FN

            for layer in lm.model.layers:
                layer.mlp.activation_fn = ACT2FN["gelu_new"]
        models[way] = (lm, torch.optim.AdamW(lm.parameters(), lr=1e-3))

    seconds = {w: [] for w in WAYS}
    loss_gap, pad = 0.0, []
    for i, batch in enumerate(batches(tokenizer, rows, args.batch, args.steps)):
        pad.append(1.0 - float(batch["attention_mask"].float().mean()))
        losses = {}
        for way in WAYS:
            lm, opt = models[way]
            with unpadded_attention(lm, enabled=way.startswith("unpadded")):
                t0 = time.perf_counter()
                loss = lm(**batch, labels=batch["input_ids"].masked_fill(batch["attention_mask"] == 0, -100),
                          use_cache=False).loss
                loss.backward()
                opt.step()
                opt.zero_grad(set_to_none=True)
                dt = time.perf_counter() - t0
            if i >= min(2, args.steps - 1):  # the first steps warm the allocator up
                seconds[way].append(dt)
            losses[way] = float(loss.detach())
        loss_gap = max(loss_gap, max(losses.values()) - min(losses.values()))
    median = {w: round(statistics.median(s), 4) for w, s in seconds.items()}
    result = {"profile": args.profile, "batch": args.batch, "steps_timed": len(seconds[WAYS[0]]), "threads": 1,
              "padding_share": round(statistics.mean(pad), 3), "seconds_per_step": median,
              "speedup_vs_sdpa_gelu_new": {w: round(median[WAYS[0]] / median[w], 3) for w in WAYS},
              "max_loss_difference": loss_gap}
    print(json.dumps(result))
    if args.out:
        Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
