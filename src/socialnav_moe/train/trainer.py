"""The TRL trainer of the SFT-style stages (``align``, ``sft``, ``moeft``): its arguments, the
trainer class and its CPU loss.

* **Trainer** (:func:`trainer_class`): TRL's ``SFTTrainer`` with ``assistant_only_loss=True``
  (the loss covers the assistant answers and their ``</s>`` only, through the chat template's
  ``{% generation %}`` marks). TRL 1.20 computes the loss itself from a fused LM head, *not*
  from the model's ``output.loss``, so the MoE load-balancing loss is added in the class's
  ``compute_loss`` override (``sum_layers coef * aux`` of
  :func:`socialnav_moe.model.moe.collect_aux_loss`). On a CPU the loss is
  :func:`plain_causal_lm_loss`. Optional batches of similar length (``group_by_length``).
* **Arguments** (:func:`training_args`): CPU-deterministic defaults — ``seed`` and
  ``data_seed`` from the stage's seed (the random sampler's order follows it), no bf16/fp16
  on CPU (bf16 autocast and TF32 on a GPU that supports them: ``precision_kwargs``), no
  gradient checkpointing unless the stage config asks (then non-reentrant, which keeps the
  aux-loss gradient), ``gradient_accumulation_steps`` from the stage config, ``max_length=None``,
  checkpoints only when the stage asks (``checkpoint_steps``), ``report_to=[]``, loss logged every step, cosine
  schedule with linear warm-up (``warmup_ratio``, LLaVA's 0.03), AdamW.
"""

from __future__ import annotations

from pathlib import Path

from socialnav_moe.errors import InputError
from socialnav_moe.training_settings import StageSettings


def precision_kwargs() -> dict:
    """The precision of every trainer (the stage's ``TrainingArguments``): on a CUDA GPU bf16
    autocast over fp32 weights (where the GPU has bf16; the optimiser keeps fp32 state) with TF32
    matrix products; on a CPU plain fp32."""
    import torch

    cuda = torch.cuda.is_available()
    return {"bf16": bool(cuda and torch.cuda.is_bf16_supported()), "fp16": False,
            "tf32": True if cuda and torch.cuda.get_device_capability()[0] >= 8 else None,
            "use_cpu": not cuda}


def check_one_gpu_per_process() -> None:
    """Refuse the Trainer's silent ``DataParallel``: with several GPUs visible to one process
    (no ``WORLD_SIZE`` from a distributed launcher), transformers would wrap the model in
    ``torch.nn.DataParallel``, whose replicas our loss and TRL's RFT loss do not handle."""
    import os

    import torch

    if torch.cuda.device_count() > 1 and "WORLD_SIZE" not in os.environ:
        raise InputError("CUDA_VISIBLE_DEVICES", f"{torch.cuda.device_count()} GPUs are visible to "
                         "one training process: pick one (CUDA_VISIBLE_DEVICES=0) or launch the "
                         "stage with a distributed launcher (one process per GPU)")


def checkpointing_kwargs(enabled: bool) -> dict:
    """Gradient (activation) checkpointing, non-reentrant (which keeps the MoE aux-loss
    gradient); ``activation_checkpointing`` is transformers' (>= 5.23) name for it."""
    return {"activation_checkpointing": enabled,
            "activation_checkpointing_kwargs": {"use_reentrant": False} if enabled else None}


def training_args(settings: StageSettings, seed: int, output_dir: str | Path, max_steps: int | None = None,
                  checkpoint_steps: int | None = None):
    """``trl.SFTConfig`` of one stage (see the module docstring); ``checkpoint_steps``: a
    checkpoint every that many steps in ``output_dir`` (:mod:`socialnav_moe.train.checkpoints`)."""
    from trl import SFTConfig

    from socialnav_moe.train.checkpoints import save_kwargs

    check_one_gpu_per_process()
    kw = dict(
        output_dir=str(output_dir), num_train_epochs=settings.epochs,
        learning_rate=settings.lr, per_device_train_batch_size=settings.batch_size,
        gradient_accumulation_steps=settings.gradient_accumulation_steps,
        weight_decay=settings.weight_decay,
        warmup_steps=settings.warmup_ratio, lr_scheduler_type="cosine",
        optim="adamw_torch", max_grad_norm=1.0,
        **precision_kwargs(), **checkpointing_kwargs(settings.gradient_checkpointing),
        max_length=None, assistant_only_loss=True, packing=False, padding_free=False,
        logging_strategy="steps", logging_steps=1, logging_first_step=True,
        **save_kwargs(checkpoint_steps), eval_strategy="no", report_to=[], disable_tqdm=True,
        seed=seed, data_seed=seed, dataloader_num_workers=settings.dataloader_workers,
        dataloader_pin_memory=False, dataloader_drop_last=False, push_to_hub=False,
        remove_unused_columns=False,  # rows carry exactly what the collator reads (to_dataset)
    )
    if max_steps is not None:
        kw["max_steps"] = max_steps
    return SFTConfig(**kw)


_TRAINER = None


def trainer_class():
    """``SFTTrainer`` that adds the MoE load-balancing loss to the training loss (created lazily).

    ``lengths=`` (one per training row, :func:`socialnav_moe.train.rows.row_length`): batches
    of similar length from transformers' ``LengthGroupedSampler`` seeded by ``data_seed`` (a
    fresh shuffle each epoch, sorted by length within groups of up to 50 batches); ``None``:
    the trainer's own uniform sampler.
    """
    global _TRAINER
    if _TRAINER is None:
        from trl import SFTTrainer

        from socialnav_moe.model.moe import collect_aux_loss
        from socialnav_moe.train.checkpoints import StrictCheckpointMixin

        class VLMTrainer(StrictCheckpointMixin, SFTTrainer):
            def __init__(self, *args, lengths: list[int] | None = None, **kwargs):
                super().__init__(*args, **kwargs)
                self.lengths = lengths

            def _get_train_sampler(self, train_dataset=None):
                if self.lengths is None:
                    return super()._get_train_sampler(train_dataset)
                return epoch_length_sampler(
                    self.args.train_batch_size * self.args.gradient_accumulation_steps,
                    self.lengths, self.args.data_seed)

            def compute_loss(self, model, inputs, return_outputs=False, num_items_in_batch=None):
                # our loss on one CPU process; TRL's through the (DDP / DeepSpeed) wrapper
                # otherwise, whose forward the gradient synchronisation needs
                if self.accelerator.num_processes == 1 and model.device.type == "cpu":
                    result = plain_causal_lm_loss(self, model, inputs, return_outputs)
                else:
                    result = super().compute_loss(model, inputs, return_outputs=return_outputs,
                                                  num_items_in_batch=num_items_in_batch)
                loss, outputs = result if return_outputs else (result, None)
                if model.training:
                    aux = collect_aux_loss(model)
                    if aux is not None:
                        loss = loss + aux.to(loss.dtype)
                        self._metrics["train"]["aux_loss"].append(float(aux.detach()))
                return (loss, outputs) if return_outputs else loss

        _TRAINER = VLMTrainer
    return _TRAINER


def epoch_length_sampler(batch_size: int, lengths: list[int], seed: int):
    """transformers' ``LengthGroupedSampler`` whose order is a function of ``(seed, epoch)``:
    epoch ``e`` shuffles with ``seed + e`` (``set_epoch``, which the Trainer calls each epoch), so
    a run resumed from a checkpoint in epoch ``e`` sees the same batches as one that never
    stopped (a single generator would restart at epoch 0's order)."""
    import torch
    from transformers.trainer_pt_utils import LengthGroupedSampler

    class EpochLengthGroupedSampler(LengthGroupedSampler):
        epoch = 0

        def set_epoch(self, epoch: int) -> None:
            self.epoch = int(epoch)

        def __iter__(self):
            self.generator = torch.Generator().manual_seed(int(seed) + self.epoch)
            return super().__iter__()

    return EpochLengthGroupedSampler(batch_size, lengths=lengths,
                                     generator=torch.Generator().manual_seed(int(seed)))


def plain_causal_lm_loss(trainer, model, inputs: dict, return_outputs: bool = False):
    """The SFT loss: mean next-token cross-entropy over the labelled (assistant) tokens, plus
    TRL's ``mean_token_accuracy`` metric.

    The LM head runs only on the hidden states that predict a labelled token (about 40% of a
    tiny dialogue's positions): the same number as the model's own ``output.loss`` and TRL's
    fused, chunked LM head (both tested), which saves memory on a GPU but costs about a third of
    a tiny model's step on a CPU, where the full logits are small. The returned outputs' logits
    are those of the labelled positions only (``[n_labelled, vocab]``).
    """
    import torch
    from transformers.modeling_outputs import CausalLMOutputWithPast

    labels = inputs["labels"][:, 1:]
    keep = labels != -100
    features = {k: v for k, v in inputs.items() if k != "labels"} | {"use_cache": False}
    hidden = model.model(**features).last_hidden_state[:, :-1]
    logits = model.lm_head(hidden[keep])
    target = labels[keep]
    loss = torch.nn.functional.cross_entropy(logits.float(), target)
    with torch.no_grad():
        mode = "train" if model.training else "eval"
        trainer._metrics[mode]["mean_token_accuracy"].append(
            float((logits.argmax(-1) == target).float().mean()) if target.numel() else 0.0)
    outputs = CausalLMOutputWithPast(loss=loss, logits=logits)
    return (loss, outputs) if return_outputs else loss
