"""LoRA for SFT and RFT (``train.sft.lora`` / ``train.rft.lora``: ``{r, alpha, targets, dropout}``).

:func:`attach` puts ``peft`` LoRA adapters (``peft.inject_adapter_in_model``, no wrapper class, so
the trainers, the loss and the MoE code see the same model) on the language model's linear
layers whose names end with one of ``targets`` (``q_proj``, ``v_proj``, ...); the vision tower's
layers of the same names are left alone. The language model's own weights are frozen; the
adapters train; everything outside the language model keeps the stage's choice (the projector
trains, the tower as ``--vision-frozen``), as in LLaVA's LoRA recipe.

:func:`merge` folds every adapter into its layer (``W + (alpha / r) B A``) and removes it, so the
stage saves a plain model of the usual layout and the next stage loads it as any other.
"""

from __future__ import annotations

import re

from socialnav_moe.training_settings import LoraSettings

LM_PREFIX = "model.language_model."


def target_pattern(targets) -> str:
    """The regular expression (``peft``'s ``target_modules`` as a full match) of the language
    model's modules whose name ends with one of ``targets``."""
    names = "|".join(re.escape(t) for t in targets)
    return rf"{re.escape(LM_PREFIX)}(.*\.)?({names})"


def attach(model, lora: LoraSettings, seed: int) -> int:
    """Add LoRA adapters to ``model`` in place (see the module docstring); returns the number of
    adapted layers. Raises ``ValueError`` when no layer matches ``targets``."""
    import torch
    from peft import LoraConfig, inject_adapter_in_model

    config = LoraConfig(r=lora.r, lora_alpha=lora.alpha, lora_dropout=lora.dropout,
                        target_modules=target_pattern(lora.targets), bias="none")
    flags = {name: p.requires_grad for name, p in model.named_parameters()}  # peft freezes all
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(int(seed))
        try:
            inject_adapter_in_model(config, model)
        except ValueError as e:
            raise ValueError(f"lora.targets {list(lora.targets)} match no linear layer of the "
                             f"language model: {e}") from None
    for name, p in model.named_parameters():
        if "lora_" in name:
            p.requires_grad_(True)
        elif name.startswith(LM_PREFIX):
            p.requires_grad_(False)
        else:
            p.requires_grad_(flags[name])
    return len(_lora_layers(model))


def _lora_layers(model):
    from peft.tuners.lora import LoraLayer

    return [(name, m) for name, m in model.named_modules() if isinstance(m, LoraLayer)]


def merge(model) -> int:
    """Fold each adapter into its base layer and put the base layer back in its place; returns
    the number of layers merged. The model is left without any ``lora_`` tensor."""
    layers = _lora_layers(model)
    for name, module in layers:
        module.merge(safe_merge=True)
        parent, _, child = name.rpartition(".")
        setattr(model.get_submodule(parent), child, module.get_base_layer())
    return len(layers)
