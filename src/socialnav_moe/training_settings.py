"""The training stages' typed settings (``profiles.<p>.train``), each paired with its stage as TRL
pairs a config with its trainer: :class:`StageSettings`, the optimiser keys every SFT-style stage
takes, with one subclass per stage, and :class:`RFTSettings` with one group per RFT method.
:mod:`socialnav_moe.settings` builds them from the validated config."""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping


@dataclasses.dataclass(frozen=True)
class LoraSettings:
    """``lora`` of ``train.sft`` / ``train.rft``: LoRA adapters (``peft``) on the language model's
    linear layers named in ``targets`` (module-name suffixes), merged into the weights when the
    stage saves (:mod:`socialnav_moe.train.lora`)."""

    r: int
    alpha: float
    targets: tuple[str, ...]
    dropout: float = 0.0

    def __post_init__(self):
        object.__setattr__(self, "targets", tuple(self.targets))


def _lora(settings) -> None:
    """``settings.lora`` as :class:`LoraSettings` (the config gives a mapping)."""
    if isinstance(settings.lora, Mapping):
        object.__setattr__(settings, "lora", LoraSettings(**settings.lora))


@dataclasses.dataclass(frozen=True)
class StageSettings:
    """What every SFT-style stage takes (``train.pretrain_lm``, ``train.align``, ``train.sft``,
    ``train.moeft``): its optimiser and batches (``trainer.training_args``). Each stage has its
    own subclass with its own fields, as TRL pairs a config with its trainer."""

    epochs: float
    lr: float
    batch_size: int
    weight_decay: float = 0.0
    warmup_ratio: float = 0.03          # LLaVA's linear warm-up
    gradient_checkpointing: bool = False
    checkpoint_steps: int | None = None  # a resumable checkpoint every N steps (train/checkpoints.py)
    gradient_accumulation_steps: int = 1  # global batch = batch_size x this x GPUs
    dataloader_workers: int = 0         # processes that open the images (LLaVA-558K: from disk)
    group_by_length: bool = False       # batches of similar length (less padding)


@dataclasses.dataclass(frozen=True)
class PretrainLMSettings(StageSettings):
    """``train.pretrain_lm`` (smoke/tiny): the language models' text-only pretraining."""

    max_samples: int | None = None      # the first N corpus dialogues


@dataclasses.dataclass(frozen=True)
class AlignSettings(StageSettings):
    """``train.align``: Step I, image-text alignment."""

    max_samples: int | None = None      # the first N corpus captions
    train_lm: bool = False              # also train the language model (tiny LMs)
    train_tower: bool = False           # also train the vision tower (tiny towers)
    caption_source: str = "caption"     # corpus folder: "caption" or "first_turn" (train/rows.py)
    corpus: str | None = None           # real data: a LLaVA-format caption set


@dataclasses.dataclass(frozen=True)
class SFTSettings(StageSettings):
    """``train.sft``: Step II, multi-turn supervised fine-tuning."""

    lora: LoraSettings | None = None    # LoRA on the language model instead of all its weights

    def __post_init__(self):
        _lora(self)


@dataclasses.dataclass(frozen=True)
class MoEFTSettings(StageSettings):
    """``train.moeft``: MoE fine-tuning of the upcycled model."""

    aux_loss_coef: float = 0.01         # the load-balancing loss (Switch / GShard)
    renormalize: bool = False           # renormalise the top-k weights (eq. 12 as written: no)


@dataclasses.dataclass(frozen=True)
class GRPOSettings:
    """GRPO / GSPO (TRL's GRPOTrainer): the rollouts and eq. 2's clip and KL."""

    num_generations: int = 8            # the group size G (the paper's 8)
    beta: float = 0.04                  # KL coefficient of eq. 2
    temperature: float = 1.0            # of the rollouts (and the before/after sampled answers)
    max_completion_length: int = 64
    steps_per_generation: int = 1       # optimiser steps per rollout batch
    epsilon_grpo: float = 0.2           # clip of token-level ratios
    epsilon_gspo: float = 3.0e-4        # clip (1-e, 1+e) of sequence-level ratios (eq. 2)
    epsilon_high_gspo: float | None = None  # an asymmetric upper bound (the GSPO paper's runs: 4e-4)
    kl_bias_correction: bool = False    # TRL's importance-weighted k3 instead of eq. 5's plain k3

    def clip(self, method: str) -> tuple[float, float]:
        """``(epsilon_low, epsilon_high)`` of eq. 2 for ``grpo`` or ``gspo``."""
        if method == "gspo":
            high = self.epsilon_gspo if self.epsilon_high_gspo is None else self.epsilon_high_gspo
            return self.epsilon_gspo, high
        return self.epsilon_grpo, self.epsilon_grpo


@dataclasses.dataclass(frozen=True)
class DPOSettings:
    """DPO (TRL's DPOTrainer), config keys ``dpo_beta`` and ``dpo_batch_size``."""

    beta: float = 0.1                   # DPO's own default; the paper gives none
    batch_size: int = 4


@dataclasses.dataclass(frozen=True)
class RFTSettings:
    """``train.rft``: what every RFT method takes, and each method's own group (``grpo``: GRPO
    and GSPO; ``dpo``), as TRL pairs a config with its trainer."""

    epochs: float
    lr: float
    batch_size: int                     # completions per optimiser step (a multiple of G)
    max_prompts: int | None = None      # a fixed subset of the training prompts
    eval_prompts: int | None = None     # held-out (validation) prompts of the before/after reward (None: all)
    eval_samples: int = 4               # sampled answers per prompt, before/after
    weight_decay: float = 0.0
    gradient_checkpointing: bool = False  # non-reentrant, as in the SFT-style stages
    checkpoint_steps: int | None = None  # a resumable checkpoint every N steps (train/checkpoints.py)
    lora: LoraSettings | None = None    # LoRA on the language model instead of all its weights
    grpo: GRPOSettings = GRPOSettings()
    dpo: DPOSettings = DPOSettings()

    def __post_init__(self):
        _lora(self)

    @classmethod
    def from_block(cls, block: Mapping[str, Any]) -> "RFTSettings":
        """The flat ``train.rft`` block: ``dpo_*`` keys to :class:`DPOSettings`, the GRPO keys to
        :class:`GRPOSettings`, the rest to this class."""
        block = dict(block)
        dpo = {k[len("dpo_"):]: block.pop(k) for k in [k for k in block if k.startswith("dpo_")]}
        grpo = {f.name: block.pop(f.name) for f in dataclasses.fields(GRPOSettings) if f.name in block}
        return cls(**block, grpo=GRPOSettings(**grpo), dpo=DPOSettings(**dpo))
