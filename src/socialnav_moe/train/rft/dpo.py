"""DPO on pairs sampled from the SFT policy (see :mod:`socialnav_moe.train.rft.stage`).

:func:`build_dpo_pairs` (chosen = the annotated answer, rejected = the lowest-SSR sample),
:func:`dpo_config` and :func:`train_dpo` (TRL's ``DPOTrainer``).
"""

from __future__ import annotations

import copy
import sys
from pathlib import Path
from typing import Callable

from socialnav_moe.proc import Stopwatch
from socialnav_moe.train.checkpoints import Resume, StrictCheckpointMixin
from socialnav_moe.train.common import metric_logger, run_trainer
from socialnav_moe.train.rft.base import _common_kwargs, _logger, to_dataset
from socialnav_moe.train.rft.generate import generate
from socialnav_moe.training_settings import RFTSettings


def build_dpo_pairs(model, processor, prompts: list[dict], references: list[str], group_size: int,
                    scorer, *, temperature: float = 1.0, max_new_tokens: int = 64, seed: int = 0,
                    sampler: Callable[[list[dict], int], list[list[str]]] | None = None) -> tuple[list[dict], dict]:
    """DPO pairs from ``group_size`` samples of the SFT policy per prompt.

    chosen = the annotated answer; rejected = the sample with the lowest SSR (``scorer``: a
    BERTScore scorer, or any ``(responses, references) -> list[float]``) against it, among the
    samples that differ from the answer after :func:`~socialnav_moe.train.rft.rewards.normalize`
    (ties: the first). A prompt whose samples all equal the answer is skipped. ``sampler(rows,
    n) -> n texts per row`` replaces the model's sampling (tests). Returns ``(pairs, stats)``;
    each pair is the prompt row plus ``chosen``/``rejected`` (conversational) and ``ssr``;
    ``stats`` holds ``built``, ``skipped``, ``samples`` and the seconds spent sampling and scoring.
    """
    from socialnav_moe.train.rft.rewards import normalize, ssr_reward

    if len(prompts) != len(references):
        raise ValueError(f"{len(prompts)} prompts but {len(references)} references")
    sampling, scoring = Stopwatch(), Stopwatch()
    with sampling:
        if sampler is None:
            samples = generate(model, processor, prompts, n=group_size, do_sample=True,
                               temperature=temperature, max_new_tokens=max_new_tokens, seed=seed)
        else:
            samples = sampler(prompts, group_size)
    plain = scorer if callable(scorer) and not hasattr(scorer, "score") else \
        (lambda ys, gs: ssr_reward(ys, gs, scorer=scorer))

    def score(ys, gs):
        with scoring:
            return plain(ys, gs)
    pairs, skipped = [], 0
    for row, ref, group in zip(prompts, references, samples):
        if len(group) != group_size:
            raise ValueError(f"sampler gave {len(group)} answers, expected {group_size}")
        wrong = [y for y in group if normalize(y) != normalize(ref)]
        if not wrong:
            skipped += 1
            continue
        ssr = [float(s) for s in score(wrong, [ref] * len(wrong))]
        worst = min(range(len(wrong)), key=lambda i: ssr[i])
        pair = {k: v for k, v in row.items() if k not in ("reference",)}
        pair.update(chosen=[{"role": "assistant", "content": ref}],
                    rejected=[{"role": "assistant", "content": wrong[worst]}], ssr=ssr[worst])
        pairs.append(pair)
    stats = {"built": len(pairs), "skipped": skipped, "samples": group_size * len(prompts),
             "clocks": {"generation": sampling, "reward": scoring}}
    print(f"rft dpo: {len(pairs)} pairs built from {len(prompts)} prompts, {skipped} skipped "
          f"(all {group_size} samples equal the annotated answer)", file=sys.stderr)
    return pairs, stats


def dpo_config(settings: RFTSettings, *, seed: int = 0, output_dir: str | Path = "dpo-trainer",
               max_steps: int | None = None, checkpoints: bool = False):
    """``trl.DPOConfig``: sigmoid loss, ``beta = dpo_beta``, RFT's lr and epochs."""
    from trl import DPOConfig

    return DPOConfig(**_common_kwargs(settings, seed, output_dir, max_steps, checkpoints),
                     per_device_train_batch_size=settings.dpo.batch_size,
                     beta=settings.dpo.beta, loss_type=["sigmoid"], max_length=None,
                     precompute_ref_log_probs=False, disable_dropout=True)


def train_dpo(model, processor, pairs: list[dict], settings: RFTSettings, seed: int, *, ml=None,
              max_steps: int | None = None, resume: Resume | None = None) -> dict:
    """DPO on ``pairs`` in place (reference: a frozen copy of the SFT policy); ``resume`` as
    :func:`socialnav_moe.train.rft.grpo.train_grpo`'s."""
    from trl import DPOTrainer

    class RFTDPOTrainer(StrictCheckpointMixin, DPOTrainer):
        pass

    if not pairs:
        return {"steps": 0, "log": [], "times": {"update": 0.0}, "cpu": {"update": 0.0}}
    ref = copy.deepcopy(model).eval()
    dataset = to_dataset(pairs, columns=("prompt", "chosen", "rejected"))

    def build(work: str):
        args = dpo_config(settings, seed=seed, output_dir=work, max_steps=max_steps,
                          checkpoints=resume is not None)
        logger = _logger(metric_logger(ml))
        return RFTDPOTrainer(model=model, ref_model=ref, args=args, train_dataset=dataset,
                          processing_class=processor, callbacks=[logger]), logger

    trainer, logger, total = run_trainer(model, seed, "socialnav-dpo-", build, resume=resume)
    return {"steps": int(trainer.state.global_step), "log": logger.history,
            "times": {"update": total.wall}, "cpu": {"update": total.cpu}}
