"""What share of the machine's matmul throughput, at their own shapes, the stages reach.

    python benchmarks/roofline_bench.py --model results/tiny/phi-siglip/align/model \
        --data results/tiny/data/augmented [--moe-model MOE_MODEL] [--threads 1 --repeats 5 --batch 16 --eval-batch 60]

For each timed piece of work of a stage:

* ``sft_step``: one SFT forward + backward on ``--batch`` training dialogues (the stage's own
  loss path; the RFT update is the same kind of step on its rollouts);
* ``moeft_step`` (with ``--moe-model``, an MoE fine-tuned model): the same step on it, experts
  and routers trainable as in MoE fine-tuning (the load-balancing loss's few products aside);
* ``eval_dialogues``: the multi-turn greedy answers of ``--eval-batch`` held-out dialogues (val.jsonl where there is one), batched
  with the key/value cache (the evaluation's ``predict`` phase and RFT's generation);

it records every matrix product the work runs (``torch.profiler`` with shapes: ``aten::mm``,
``aten::addmm``, ``aten::bmm``), replays exactly those products alone on random tensors of the
same shapes, and reports

* ``matmul_gflops``: the products' floating-point operations (2 m k n each);
* ``work_s`` (median of ``--repeats`` after a warm-up) and ``matmul_alone_s`` (the replay);
* ``share = matmul_alone_s / work_s``: the share of the machine's throughput at those shapes
  the work reaches (1: all its time is spent in matrix products as fast as they run alone);
* ``gflops_per_s``: the work's matmul operations over its wall time, beside
  ``peak_gflops_per_s``, a 1024^3 product on the same threads.

Writes ``benchmarks/results/roofline.json``.
"""

from __future__ import annotations

import argparse
import collections
import json
import statistics
import tempfile
import time
from pathlib import Path

from socialnav_moe.data.records import held_out_split, load_split
from socialnav_moe.evaluate.predict import load_images, predict_batch
from socialnav_moe.settings import profile_settings
from socialnav_moe.train.rows import dialogue_rows, to_dataset
from socialnav_moe.train.sft import set_trainable
from socialnav_moe.train.trainer import plain_causal_lm_loss, trainer_class, training_args

MATMULS = ("aten::mm", "aten::addmm", "aten::bmm")


def median_seconds(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats + 1):  # the first is a warm-up
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times[1:])


def matmul_shapes(fn) -> collections.Counter:
    """``(op, shapes of its operands)`` -> calls, of one run of ``fn``."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        fn()
    calls = collections.Counter()
    for ev in prof.events():
        if ev.name in MATMULS:
            shapes = tuple(tuple(s) for s in ev.input_shapes if s)
            calls[(ev.name, shapes)] += 1
    return calls


def flops(op: str, shapes: tuple) -> int:
    """2 m k n of one product (``addmm``: bias, a, b; ``bmm``: batch too)."""
    if op == "aten::addmm":
        shapes = shapes[1:]
    a, b = shapes[0], shapes[1]
    if op == "aten::bmm":
        return 2 * a[0] * a[1] * a[2] * b[2]
    return 2 * a[0] * a[1] * b[1]


def replay_seconds(calls: collections.Counter, repeats: int) -> float:
    """Wall seconds of running every recorded product alone, on random tensors."""
    import torch

    jobs = []
    for (op, shapes), n in calls.items():
        ts = [torch.randn(s) for s in shapes]
        fn = {"aten::mm": torch.mm, "aten::bmm": torch.bmm, "aten::addmm": torch.addmm}[op]
        jobs.append((fn, ts, n))

    def run():
        for fn, ts, n in jobs:
            for _ in range(n):
                fn(*ts)
    return median_seconds(run, repeats)


def peak_gflops(repeats: int) -> float:
    import torch

    a, b = torch.randn(1024, 1024), torch.randn(1024, 1024)
    return 2 * 1024 ** 3 / median_seconds(lambda: torch.mm(a, b), repeats) / 1e9


def measure(name: str, fn, repeats: int, peak: float) -> dict:
    work = median_seconds(fn, repeats)
    calls = matmul_shapes(fn)
    total = sum(flops(op, s) * n for (op, s), n in calls.items())
    alone = replay_seconds(calls, repeats)
    out = {"work_s": round(work, 4), "matmul_gflops": round(total / 1e9, 3),
           "matmul_alone_s": round(alone, 4), "share": round(alone / work, 3),
           "gflops_per_s": round(total / work / 1e9, 2), "peak_gflops_per_s": round(peak, 2),
           "products": sum(calls.values()), "distinct_shapes": len(calls)}
    print(f"{name}: {out['work_s']} s, matmuls alone {out['matmul_alone_s']} s: share {out['share']}, "
          f"{out['gflops_per_s']} GFLOP/s (peak {out['peak_gflops_per_s']})")
    return out


def sft_step(model, processor, records, data: str, settings):
    rows = dialogue_rows(records, Path(data) / "images", "multi")
    dataset = to_dataset(rows)
    work = tempfile.mkdtemp()
    trainer = trainer_class()(model=model, args=training_args(settings, 0, work, max_steps=1),
                              train_dataset=dataset, processing_class=processor)
    batch = trainer.data_collator([dataset[i] for i in range(len(rows))])
    model.train()

    def step():
        model.zero_grad(set_to_none=True)
        plain_causal_lm_loss(trainer, model, dict(batch)).backward()
    return step, list(batch["input_ids"].shape)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True, help="dataset folder (train.jsonl, val.jsonl, images/)")
    ap.add_argument("--moe-model", default=None, help="an MoE fine-tuned model: its training step too")
    ap.add_argument("--profile", default="tiny")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--eval-batch", type=int, default=60)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", default="benchmarks/results/roofline.json")
    args = ap.parse_args()

    import torch

    from socialnav_moe import config
    from socialnav_moe.model.weights import load

    torch.set_num_threads(args.threads)
    profile = profile_settings(config.load("config.yaml"), args.profile)
    model, processor = load(args.model)
    peak = peak_gflops(args.repeats)
    train = load_split(args.data, "train", profile.action_regex)[: args.batch]
    held_out = load_split(args.data, held_out_split(args.data), profile.action_regex)[: args.eval_batch]
    images = load_images(held_out, Path(args.data) / "images")
    set_trainable(model, vision_frozen=True)
    step, tokens = sft_step(model, processor, train, args.data, profile.stage("sft"))
    result = {"model": args.model, "threads": args.threads, "repeats": args.repeats,
              "sft_step": {"tokens": tokens, **measure("sft_step", step, args.repeats, peak)}}
    if args.moe_model:
        from socialnav_moe.train import moeft

        moe, moe_processor = load(args.moe_model)
        moeft.set_trainable(moe)
        step, tokens = sft_step(moe, moe_processor, train, args.data, profile.stage("moeft"))
        result["moeft_step"] = {"model": args.moe_model, "tokens": tokens,
                                **measure("moeft_step", step, args.repeats, peak)}
    model.eval()
    with torch.no_grad():
        result["eval_dialogues"] = {"dialogues": len(held_out), **measure(
            "eval_dialogues", lambda: predict_batch(model, processor, held_out, images), args.repeats, peak)}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
