
"""One SFT step (forward + backward) of a model on one batch of dialogues: the loss from the
model's own logits (what the stages use on a CPU) against TRL's fused, chunked LM head.

    python benchmarks/sft_step_bench.py --model results/tiny/phi-siglip/align/model \
        --data results/tiny/data/augmented [--batch 16 --repeats 5 --threads 1]

Prints one JSON line (median seconds per step of each path) and writes it to --out.

    python benchmarks/sft_step_bench.py --breakdown 20 --model ... --data ... \
        --out benchmarks/results/sft_step_breakdown.json

runs the SFT stage's own trainer (``train.common.train``, the profile's ``train.sft``
settings, every training dialogue) for 20 steps and splits its wall time into the collator
(TRL's vision collator: the processor on the images and the chat template), the loss forward,
the backward, gradient clipping, the optimiser step and the rest (sampler, scheduler,
callbacks, logging): where a stage's step goes beyond the forward and backward timed above,
which it also times in the same process (``isolated_step_seconds``, the tower frozen as there).
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

from socialnav_moe.data.records import load_split
from socialnav_moe.settings import profile_settings
from socialnav_moe.train.rows import dialogue_rows, to_dataset
from socialnav_moe.train.sft import set_trainable
from socialnav_moe.train.trainer import plain_causal_lm_loss, trainer_class, training_args


class Clock:
    """Summed wall seconds and calls of the functions wrapped by :meth:`wrap`."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._undo: list = []

    def add(self, name: str, dt: float) -> None:
        self.seconds[name] = self.seconds.get(name, 0.0) + dt
        self.calls[name] = self.calls.get(name, 0) + 1

    def wrap(self, owner, attr: str, name: str) -> None:
        inner = getattr(owner, attr)

        def timed(*a, **kw):
            t0 = time.perf_counter()
            try:
                return inner(*a, **kw)
            finally:
                self.add(name, time.perf_counter() - t0)
        setattr(owner, attr, timed)
        self._undo.append(lambda: setattr(owner, attr, inner))

    def time_optimizer_steps(self) -> None:
        """Time every optimiser step (torch's global step hooks) as ``optimizer_step``."""
        from torch.optim.optimizer import register_optimizer_step_post_hook, register_optimizer_step_pre_hook

        started: list[float] = []
        pre = register_optimizer_step_pre_hook(
            lambda *a: started.append(time.perf_counter()))
        post = register_optimizer_step_post_hook(
            lambda *a: self.add("optimizer_step", time.perf_counter() - started.pop()))
        self._undo += [pre.remove, post.remove]

    def restore(self) -> None:
        """Undo every wrap and hook, last first."""
        while self._undo:
            self._undo.pop()()


def breakdown(model, processor, records, data: str, settings, steps: int, repeats: int) -> dict:
    """Wall seconds of ``steps`` steps of the SFT stage's trainer, by part (see the docstring)."""
    import accelerate
    from trl.trainer import sft_trainer

    from socialnav_moe.train import common

    set_trainable(model, vision_frozen=True)  # the final recipe's SFT (the tower frozen)
    isolated, tokens = step_paths(model, processor, records[: settings.batch_size], data, settings, repeats)
    rows = dialogue_rows(records, Path(data) / "images", "multi")
    clock = Clock()
    clock.wrap(sft_trainer.DataCollatorForVisionLanguageModeling, "__call__", "collate")
    clock.wrap(trainer_class(), "compute_loss", "loss_forward")
    clock.wrap(accelerate.Accelerator, "backward", "backward")
    clock.wrap(accelerate.Accelerator, "clip_grad_norm_", "clip_grad_norm")
    clock.time_optimizer_steps()
    try:
        t0 = time.perf_counter()
        common.train(model, processor, rows, settings, seed=0, max_steps=steps)
        total = time.perf_counter() - t0
    finally:
        clock.restore()
    parts = {k: round(v / steps, 4) for k, v in clock.seconds.items()}
    parts["rest"] = round(total / steps - sum(parts.values()), 4)
    return {"steps": steps, "batch": settings.batch_size, "samples": len(rows),
            "seconds_per_step": round(total / steps, 4), "parts_seconds_per_step": parts,
            "calls": clock.calls, "isolated_step_seconds": isolated, "isolated_step_tokens": tokens}


def step_paths(model, processor, records, data: str, settings, repeats: int) -> tuple[dict, list[int]]:
    """Median seconds of one forward + backward on one batch of ``records`` by each loss path,
    and the batch's ``[dialogues, tokens]``."""
    rows = dialogue_rows(records, Path(data) / "images", "multi")
    dataset = to_dataset(rows)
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
            for _ in range(repeats + 1):  # the first is a warm-up
                model.zero_grad(set_to_none=True)
                t0 = time.perf_counter()
                step().backward()
                times.append(time.perf_counter() - t0)
            seconds[name] = round(statistics.median(times[1:]), 4)
    model.zero_grad(set_to_none=True)
    return seconds, list(batch["input_ids"].shape)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--profile", default="tiny")
    ap.add_argument("--batch", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--breakdown", type=int, default=None, metavar="STEPS",
                    help="time STEPS steps of the SFT stage's trainer by part instead")
    ap.add_argument("--out", default="benchmarks/results/sft_step.json")
    args = ap.parse_args()

    import torch

    from socialnav_moe import config
    from socialnav_moe.model.weights import load

    torch.set_num_threads(args.threads)
    cfg = config.load("config.yaml")
    model, processor = load(args.model)
    profile = profile_settings(cfg, args.profile)
    settings, records = profile.stage("sft"), load_split(args.data, "train", profile.action_regex)
    if args.breakdown:
        result = {"model": args.model, "threads": args.threads,
                  **breakdown(model, processor, records, args.data, settings, args.breakdown, args.repeats)}
        return _write(result, args.out)
    seconds, tokens = step_paths(model, processor, records[: args.batch],
                                 args.data, settings, args.repeats)
    result = {"model": args.model, "batch": tokens[0], "tokens": tokens,
              "threads": args.threads, "seconds_per_step": seconds}
    _write(result, args.out)


def _write(result: dict, out: str) -> None:
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    Path(out).write_text(json.dumps(result, indent=2) + "\n", encoding="utf-8")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
