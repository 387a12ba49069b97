"""Settings, prompts and shared trainer arguments of the RFT stage (:mod:`socialnav_moe.train.rft.stage`).

* **Prompts** (:func:`rft_prompts`, :func:`select_prompts`, :func:`to_dataset`): the image and
  the dialogue up to the action question (or the action question alone), with the annotated
  action answer as ``reference``.
* The ``TrainingArguments`` both RFT trainers share (:func:`_common_kwargs`) and the per-step
  log forwarding (:func:`_logger`).

Settings: :class:`socialnav_moe.settings.RFTSettings` (``profiles.<p>.train.rft``).
"""

from __future__ import annotations

import random
from pathlib import Path
from typing import Sequence

from socialnav_moe.training_settings import RFTSettings

METHODS = ("dpo", "grpo", "gspo")
IMPORTANCE_LEVEL = {"grpo": "token", "gspo": "sequence"}
# TRL's per-step log keys forwarded to MLflow (others, e.g. profiling, are left out).
LOGGED_KEYS = (
    "loss", "grad_norm", "learning_rate", "reward", "reward_std", "kl", "entropy",
    "frac_reward_zero_std", "completions/mean_length", "completions/min_length",
    "completions/max_length", "completions/clipped_ratio", "clip_ratio/low_mean",
    "clip_ratio/high_mean", "clip_ratio/region_mean", "step_time", "policy_loss",
    "rewards/chosen", "rewards/rejected", "rewards/accuracies", "rewards/margins",
    "logps/chosen", "logps/rejected", "mean_token_accuracy",
)


# ----------------------------------------------------------------------------- prompts
def rft_prompts(records: Sequence[dict], turns: str, images_dir: str | Path | None = None) -> list[dict]:
    """One RFT row per record: ``{"id", "prompt", "reference"[, "images"]}``.

    ``prompt`` is the chat up to and including the action question, string contents, no
    ``<image>`` (TRL inserts the image part before the first user text): the ground-truth
    earlier turns for ``turns="multi"``, the action question alone for ``"single"``.
    ``reference`` is the annotated action answer. With ``images_dir`` each row also carries
    ``images: [PIL image]`` (TRL's vision column).
    """
    from socialnav_moe.data import snei
    from socialnav_moe.data.records import action_prompt, load_image

    if turns not in ("multi", "single"):
        raise ValueError(f"turns must be 'multi' or 'single', got {turns!r}")
    rows = []
    for rec in records:
        row = {"id": rec.get("id"), "prompt": action_prompt(rec, turns),
               "reference": snei.action_turn(rec)[1]}
        if images_dir is not None:
            row["images"] = [load_image(images_dir, rec["image"])]
        rows.append(row)
    return rows


def select_prompts(rows: list[dict], max_prompts: int | None, seed: int = 0) -> list[dict]:
    """A fixed random subset of ``max_prompts`` rows (all rows when None), in file order.

    The subset depends on ``seed`` only (not on the method), so every RFT recipe of a seed sees
    the same prompts.
    """
    if max_prompts is None or max_prompts >= len(rows):
        return list(rows)
    keep = sorted(random.Random(seed).sample(range(len(rows)), max_prompts))
    return [rows[i] for i in keep]


def to_dataset(rows: list[dict], columns: Sequence[str] = ("prompt", "reference")):
    """A ``datasets.Dataset`` of ``columns`` plus the PIL ``images`` (stored as an Image feature)."""
    from datasets import Dataset

    if not rows:
        raise ValueError("no RFT prompts")
    data = {c: [r[c] for r in rows] for c in columns}
    if "images" in rows[0]:
        data["images"] = [r["images"] for r in rows]
    return Dataset.from_dict(data)


# ----------------------------------------------------------------------------- trainers
def _common_kwargs(settings: RFTSettings, seed: int, output_dir, max_steps: int | None,
                   checkpoints: bool = False) -> dict:
    """``checkpoints``: a resumable checkpoint every ``settings.checkpoint_steps`` steps in
    ``output_dir`` (:mod:`socialnav_moe.train.checkpoints`)."""
    from socialnav_moe.train.checkpoints import save_kwargs
    from socialnav_moe.train.trainer import (
        check_one_gpu_per_process,
        checkpointing_kwargs,
        precision_kwargs,
    )

    check_one_gpu_per_process()
    kw = dict(output_dir=str(output_dir), num_train_epochs=settings.epochs,
              learning_rate=settings.lr, gradient_accumulation_steps=1,
              weight_decay=settings.weight_decay, lr_scheduler_type="constant",
              optim="adamw_torch", max_grad_norm=1.0, logging_strategy="steps", logging_steps=1,
              logging_first_step=True, eval_strategy="no",
              **save_kwargs(settings.checkpoint_steps if checkpoints else None), report_to=[],
              disable_tqdm=True, seed=seed, data_seed=seed, dataloader_num_workers=0,
              dataloader_pin_memory=False, push_to_hub=False, remove_unused_columns=False,
              **precision_kwargs(), **checkpointing_kwargs(settings.gradient_checkpointing))
    if max_steps is not None:
        kw["max_steps"] = max_steps
    return kw


def _logger(base):
    """``common.metric_logger`` forwarding the RFT keys, also keeping every log dict."""
    base.KEYS = LOGGED_KEYS
    base.history = []
    on_log = base.on_log

    def on_log_all(args, state, control, logs=None, **kwargs):
        if logs:
            base.history.append({"step": int(state.global_step),
                                 **{k: v for k, v in logs.items() if isinstance(v, (int, float))}})
        return on_log(args, state, control, logs=logs, **kwargs)

    def on_train_begin(args, state, control, **kwargs):
        if state.global_step and not base.history:  # resumed: the logs before the checkpoint
            base.history = [{"step": int(h["step"]), **{k: v for k, v in h.items()
                                                        if isinstance(v, (int, float)) and k != "step"}}
                            for h in state.log_history if "step" in h]
        return on_train_begin_base(args, state, control, **kwargs)

    on_train_begin_base = base.on_train_begin
    base.on_log = on_log_all
    base.on_train_begin = on_train_begin
    return base
