"""GRPO / GSPO with TRL's ``GRPOTrainer`` (paper eqs. 2-5; see :mod:`socialnav_moe.train.rft.stage`).

:func:`grpo_config` (token-level ratios for GRPO, sequence-level for GSPO),
:func:`grpo_trainer_class` (our reference model, timed generation and rollout) and
:func:`train_grpo`.
"""

from __future__ import annotations

import copy
from pathlib import Path

from socialnav_moe.proc import Stopwatch
from socialnav_moe.train.checkpoints import Resume
from socialnav_moe.train.common import metric_logger, run_trainer
from socialnav_moe.train.rft.adapters import RewardAdapter
from socialnav_moe.train.rft.base import IMPORTANCE_LEVEL, _common_kwargs, _logger, to_dataset
from socialnav_moe.training_settings import RFTSettings


def _split(parts: dict[str, Stopwatch], total: Stopwatch, rest: str) -> tuple[dict, dict]:
    """``(wall, cpu)`` dicts of ``parts`` plus ``rest`` = ``total`` minus the parts."""
    wall = {k: v.wall for k, v in parts.items()}
    cpu = {k: v.cpu for k, v in parts.items()}
    wall[rest] = max(0.0, total.wall - sum(wall.values()))
    cpu[rest] = max(0.0, total.cpu - sum(cpu.values()))
    return wall, cpu


def grpo_config(method: str, settings: RFTSettings, *, seed: int = 0, output_dir: str | Path = "rft-trainer",
                max_steps: int | None = None, checkpoints: bool = False):
    """``trl.GRPOConfig`` of GRPO (token-level ratio) or GSPO (sequence-level ratio, eq. 3).

    ``settings`` is a ``train.rft`` block: ``batch_size`` completions per optimiser step (a
    multiple of ``num_generations``), ``steps_per_generation`` optimiser steps per rollout
    batch, ``beta`` (KL, eq. 2/5; must be > 0), ``epsilon_grpo`` or ``epsilon_gspo`` (the clip
    ``(1 - e, 1 + e)`` of eq. 2; ``epsilon_high_gspo`` sets an asymmetric upper bound, as the
    GSPO paper's runs), ``kl_bias_correction`` (False: eq. 5's plain k3; True: TRL's
    importance-weighted k3), ``temperature``, ``max_completion_length``, ``lr``, ``epochs``.
    """
    from trl import GRPOConfig

    if method not in IMPORTANCE_LEVEL:
        raise ValueError(f"GRPO-style method must be 'grpo' or 'gspo', got {method!r}")
    g_set = settings.grpo
    beta = g_set.beta
    if beta <= 0:
        raise ValueError(f"rft.beta must be > 0 (the KL term of eq. 2), got {beta}")
    g, bs = g_set.num_generations, settings.batch_size  # whole groups a step: config.rft_problem checks
    eps, eps_high = g_set.clip(method)
    return GRPOConfig(
        **_common_kwargs(settings, seed, output_dir, max_steps, checkpoints),
        per_device_train_batch_size=bs, steps_per_generation=g_set.steps_per_generation,
        num_generations=g, num_iterations=1, max_completion_length=g_set.max_completion_length,
        temperature=g_set.temperature, top_p=1.0, top_k=0,
        beta=beta, epsilon=eps, epsilon_high=eps_high,
        use_bias_correction_kl=g_set.kl_bias_correction,
        importance_sampling_level=IMPORTANCE_LEVEL[method], loss_type="grpo",
        scale_rewards="group", disable_dropout=True, shuffle_dataset=True,
        mask_truncated_completions=False, log_completions=False, pad_to_multiple_of=None,
    )


_GRPO = None


def grpo_trainer_class():
    """``GRPOTrainer`` that (1) takes the reference model as an argument (a frozen copy of the
    SFT policy: TRL would rebuild it with ``from_pretrained``, which does not know our model
    layout, e.g. Phi's LM-head bias) and (2) times generation and the whole rollout."""
    global _GRPO
    if _GRPO is None:
        from trl import GRPOTrainer
        from trl.trainer.utils import add_fused_lm_head, disable_dropout_in_model

        from socialnav_moe.train.checkpoints import StrictCheckpointMixin

        class RFTGRPOTrainer(StrictCheckpointMixin, GRPOTrainer):
            def __init__(self, *a, ref_model=None, args=None, **kw):
                beta = float(args.beta)
                args.beta = 0.0  # no reference model built by TRL ...
                try:
                    super().__init__(*a, args=args, **kw)
                finally:
                    args.beta = beta
                self.beta = beta  # ... ours instead
                if beta != 0.0:
                    if ref_model is None:
                        raise ValueError("beta > 0 needs a reference model")
                    ref_model.eval()
                    for p in ref_model.parameters():
                        p.requires_grad_(False)
                    if args.disable_dropout:
                        disable_dropout_in_model(ref_model)
                    add_fused_lm_head(ref_model, temperature=self.temperature,
                                      cast_lm_head_to_fp32=args.cast_lm_head_to_fp32)
                    self.ref_model = self.accelerator.prepare_model(ref_model, evaluation_mode=True)
                self.clocks = {"generation": Stopwatch(), "rollout": Stopwatch()}

            def _generate(self, prompts):
                with self.clocks["generation"]:
                    return super()._generate(prompts)

            def _generate_and_score_completions(self, inputs):
                with self.clocks["rollout"]:
                    return super()._generate_and_score_completions(inputs)

        _GRPO = RFTGRPOTrainer
    return _GRPO


def train_grpo(model, processor, rows: list[dict], method: str, reward: RewardAdapter, settings: RFTSettings,
               seed: int, *, ml=None, max_steps: int | None = None, resume: Resume | None = None) -> dict:
    """GRPO / GSPO on ``rows`` in place; returns ``{"steps", "log", "times", "cpu"}``: the wall
    and CPU seconds of generation (sampling the groups), reward, the other rollout forwards
    (reference and old-policy log-probabilities) and the update (forward + backward + step).
    ``resume``: checkpoints in its folder, and continue from the newest (``run_trainer``); a
    resumed run's ``log`` starts with the trainer state's logs of the steps before it."""
    ref = copy.deepcopy(model)
    dataset = to_dataset(rows)

    def build(work: str):
        args = grpo_config(method, settings, seed=seed, output_dir=work, max_steps=max_steps,
                           checkpoints=resume is not None)
        logger = _logger(metric_logger(ml))
        return grpo_trainer_class()(model=model, reward_funcs=[reward], args=args,
                                    train_dataset=dataset, processing_class=processor,
                                    callbacks=[logger], ref_model=ref), logger

    trainer, logger, total = run_trainer(model, seed, "socialnav-rft-", build,
                                         before=reward.clock.reset, resume=resume)
    gen, rollout = trainer.clocks["generation"], trainer.clocks["rollout"]
    wall, cpu = _split({"generation": gen, "reward": reward.clock}, rollout, "rollout_forwards")
    up_wall, up_cpu = _split({"rollout": rollout}, total, "update")
    wall["update"], cpu["update"] = up_wall["update"], up_cpu["update"]
    return {"steps": int(trainer.state.global_step), "log": logger.history, "times": wall, "cpu": cpu}
