"""Shared pieces of the training stages (``align``, ``sft``, ``moeft``).

* **Rows** in TRL's conversational vision format, ``{"messages": [{"role", "content"}...],
  "images": [PIL image]}``, with the literal ``<image>`` removed from the first user turn
  (TRL's collator inserts the image placeholder before the first user text itself):
  :func:`dialogue_rows` (``turns="multi"``: one sample per dialogue, every assistant answer
  supervised; ``turns="single"``: one sample per question/answer pair, no history, the image
  with every sample) and :func:`caption_rows` (Step I: instruction + caption).
* **Trainer**: TRL's ``SFTTrainer`` with ``assistant_only_loss=True`` (the loss covers the
  assistant answers and their ``</s>`` only, through the chat template's ``{% generation %}``
  marks). TRL 1.20 computes the loss itself from a fused LM head, *not* from the model's
  ``output.loss``, so the MoE load-balancing loss is added in :func:`trainer_class`'s
  ``compute_loss`` override (``sum_layers coef * aux`` of :func:`socialnav_moe.model.collect_aux_loss`).
* **Arguments** (:func:`training_args`): CPU-deterministic defaults — ``seed`` and
  ``data_seed`` from the stage's seed (the random sampler's order follows it), no bf16/fp16
  on CPU (bf16 on a GPU that supports it), no gradient checkpointing unless the stage config
  asks (then non-reentrant, which keeps the aux-loss gradient), ``max_length=None``, no
  checkpoints (``save_strategy="no"``), ``report_to=[]``, loss logged every step, cosine
  schedule with linear warm-up (``warmup_ratio``, LLaVA's 0.03), AdamW.
* **Tracking**: :class:`MetricLogger` sends ``loss`` (and grad norm, learning rate, token
  accuracy, aux loss) per step to the MLflow run, batched.
* **Timing**: :class:`Timer` splits the wall time since the process started into
  ``start`` (imports, config, model build/load, trainer set-up), ``data``, ``steps`` and
  ``save``, and prints it to stderr at the end.
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Iterable

from socialnav_moe import config
from socialnav_moe.errors import InputError

IMAGE_TOKEN = "<image>"
STAGE_DEFAULTS = {"weight_decay": 0.0, "warmup_ratio": 0.03, "max_samples": None,
                  "aux_loss_coef": 0.01, "renormalize": False, "train_lm": False,
                  "gradient_checkpointing": False}


# ----------------------------------------------------------------------------- timing
def _process_start() -> float:
    """Wall-clock time this process started (psutil; else now)."""
    try:
        import psutil

        return float(psutil.Process(os.getpid()).create_time())
    except Exception:  # noqa: BLE001 - best effort
        return time.time()


class Timer:
    """Accumulates wall time per phase; the first phase starts when the process did."""

    ORDER = ("start", "data", "steps", "save")

    def __init__(self, since_process_start: bool = True):
        self.last = _process_start() if since_process_start else time.time()
        self.phases: dict[str, float] = {}

    def mark(self, phase: str) -> float:
        """Charge the time since the previous mark to ``phase``; return it."""
        now = time.time()
        dt = max(0.0, now - self.last)
        self.phases[phase] = self.phases.get(phase, 0.0) + dt
        self.last = now
        return dt

    def as_dict(self) -> dict[str, float]:
        names = [p for p in self.ORDER if p in self.phases] + [p for p in self.phases if p not in self.ORDER]
        out = {p: round(self.phases[p], 2) for p in names}
        out["total"] = round(sum(self.phases.values()), 2)
        return out

    def report(self, stage: str, ml=None) -> dict[str, float]:
        d = self.as_dict()
        print(f"timing {stage}: " + ", ".join(f"{k} {v:.1f}s" for k, v in d.items()), file=sys.stderr)
        if ml is not None:
            ml.log_metrics({f"time_{k}_s": v for k, v in d.items()})
        return d


def quiet() -> None:
    """No progress bars from transformers / datasets (weights loading, shard writing, map)."""
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()
    try:
        import datasets

        datasets.disable_progress_bars()
    except ImportError:  # pragma: no cover
        pass


def set_threads() -> int:
    """``torch.set_num_threads($OMP_NUM_THREADS)`` (all cores if unset); returns the count.

    The workflow runs two jobs side by side on two cores and gives each ``OMP_NUM_THREADS=1``.
    """
    import torch

    n = int(os.environ.get("OMP_NUM_THREADS") or os.cpu_count() or 1)
    torch.set_num_threads(max(1, n))
    return max(1, n)


# ----------------------------------------------------------------------------- settings
def stage_settings(cfg: dict, profile: str, stage: str) -> dict:
    """``profiles.<profile>.train.<stage>`` with the defaults of :data:`STAGE_DEFAULTS` filled in."""
    s = dict(config.profile_settings(cfg, profile)["train"][stage])
    return {**STAGE_DEFAULTS, **s}


def model_sizes(settings: dict) -> dict:
    """The ``sizes`` argument of :func:`socialnav_moe.model.build` from a profile's ``model``."""
    model = settings["model"]
    if "text" not in model or "vision" not in model:
        raise ValueError("this profile builds no tiny model (no model.text / model.vision)")
    t, v = model["text"], model["vision"]
    sizes = dict(hidden=t["hidden"], layers=t["layers"], heads=t["heads"],
                 intermediate=t["intermediate"], max_positions=t["max_positions"],
                 image_size=v["image_size"], patch=v["patch"], vision_hidden=v["hidden"],
                 vision_layers=v["layers"], vision_heads=v["heads"],
                 vision_intermediate=v["intermediate"])
    if "kv_heads" in t:
        sizes["kv_heads"] = t["kv_heads"]
    return sizes


def parse_bool(value: str | bool) -> bool:
    """``true/false/yes/no/1/0`` -> bool (argparse helper)."""
    if isinstance(value, bool):
        return value
    v = str(value).strip().lower()
    if v in ("true", "yes", "1", "frozen"):
        return True
    if v in ("false", "no", "0", "trained"):
        return False
    raise ValueError(f"expected true or false, got {value!r}")


# ----------------------------------------------------------------------------- freezing
def freeze(module) -> None:
    """``requires_grad=False`` for every parameter of ``module``."""
    for p in module.parameters():
        p.requires_grad_(False)


def unfreeze(module) -> None:
    for p in module.parameters():
        p.requires_grad_(True)


def trainable_counts(model) -> dict[str, int]:
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return {"parameters": total, "trainable": trainable}


# ----------------------------------------------------------------------------- rows
def strip_image_token(text: str) -> str:
    """The question without the literal ``<image>`` (and the newline after it)."""
    return text.replace(IMAGE_TOKEN + "\n", "").replace(IMAGE_TOKEN, "").strip()


def load_image(images_dir: str | Path, rel: str):
    """An RGB PIL image, fully loaded (the file is closed)."""
    from PIL import Image

    with Image.open(Path(images_dir) / rel) as im:
        return im.convert("RGB")


def dialogue_messages(record: dict, turns: str) -> list[list[dict]]:
    """The chat samples of one record: ``[whole dialogue]`` (multi) or one per pair (single)."""
    from socialnav_moe.data import snei

    pairs = [(strip_image_token(q), a) for q, a in snei.pairs(record)]
    if turns == "multi":
        msgs = []
        for q, a in pairs:
            msgs += [{"role": "user", "content": q}, {"role": "assistant", "content": a}]
        return [msgs]
    if turns == "single":
        return [[{"role": "user", "content": q}, {"role": "assistant", "content": a}] for q, a in pairs]
    raise ValueError(f"turns must be 'multi' or 'single', got {turns!r}")


def dialogue_rows(records: Iterable[dict], images_dir: str | Path, turns: str = "multi") -> list[dict]:
    """TRL rows of validated records (see the module docstring); the image goes with every row."""
    rows = []
    for rec in records:
        image = load_image(images_dir, rec["image"])
        for msgs in dialogue_messages(rec, turns):
            rows.append({"messages": msgs, "images": [image]})
    return rows


def load_split(data_dir: str | Path, split: str = "train", cfg: dict | None = None) -> list[dict]:
    """Validated records of ``DATA/<split>.jsonl`` (images under ``DATA/images``)."""
    from socialnav_moe.data import snei

    data_dir = Path(data_dir)
    return snei.load_dataset(data_dir / f"{split}.jsonl", data_dir / "images",
                             config.action_question_regex(cfg))


def caption_rows(corpus: str | Path, max_samples: int | None = None) -> list[dict]:
    """Step I rows: the first ``max_samples`` corpus images, instruction + caption each.

    ``corpus`` is a pretraining corpus folder (``captions.jsonl`` + ``images.npy``, smoke/tiny)
    or a LLaVA-format alignment set (a ``.json``/``.jsonl`` of records whose first human turn
    holds ``<image>`` and whose gpt answer is the caption, images under ``images/``).
    """
    import numpy as np
    from PIL import Image

    from socialnav_moe.train.instructions import caption_instruction
    from socialnav_moe.train.tokenizer_stage import corpus_captions

    corpus = Path(corpus)
    if (corpus / "images.npy").is_file():
        captions = corpus_captions(corpus)
        images = np.load(corpus / "images.npy", mmap_mode="r")
        if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
            raise InputError(corpus / "images.npy", f"expected uint8 N x H x W x 3, got "
                             f"{images.dtype} {tuple(images.shape)}")
        if len(images) != len(captions):
            raise InputError(corpus, f"{len(images)} images but {len(captions)} captions")
        n = len(captions) if max_samples is None else min(int(max_samples), len(captions))
        return [{"messages": [{"role": "user", "content": caption_instruction(i)},
                              {"role": "assistant", "content": captions[i]}],
                 "images": [Image.fromarray(np.asarray(images[i]))]} for i in range(n)]
    return _llava_caption_rows(corpus, max_samples)


def _llava_caption_rows(corpus: Path, max_samples: int | None) -> list[dict]:
    """Rows of a LLaVA-format alignment set (e.g. LLaVA-558K's ``blip_laion_cc_sbu_558k.json``)."""
    from socialnav_moe.data.snei import read_records

    files = sorted([*corpus.glob("*.json"), *corpus.glob("*.jsonl")])
    if len(files) != 1:
        raise InputError(corpus, "expected images.npy + captions.jsonl, or exactly one LLaVA-format "
                         f".json/.jsonl file, found {[f.name for f in files]}")
    images_dir = corpus / "images"
    rows = []
    for i, rec in enumerate(read_records(files[0])):
        if max_samples is not None and len(rows) >= int(max_samples):
            break
        try:
            conv = rec["conversations"]
            question, answer = conv[0]["value"], conv[1]["value"]
            image = rec["image"]
        except (KeyError, IndexError, TypeError):
            raise InputError(files[0], "expected 'image' and a human/gpt 'conversations' pair",
                             record=rec.get("id", f"record {i + 1}") if isinstance(rec, dict)
                             else f"record {i + 1}") from None
        try:
            img = load_image(images_dir, image)
        except OSError as exc:
            raise InputError(files[0], f"cannot read image {image!r}: {exc}", record=rec.get("id")) from None
        rows.append({"messages": [{"role": "user", "content": strip_image_token(question)},
                                  {"role": "assistant", "content": answer}], "images": [img]})
    if not rows:
        raise InputError(files[0], "no records")
    return rows


def to_dataset(rows: list[dict]):
    """A ``datasets.Dataset`` of the rows' messages; the images stay in memory.

    ``Dataset.from_list`` would PNG-encode every image into Arrow (seconds for thousands of
    small images); instead the dataset holds the messages and a row index, and a format
    transform hands each accessed row its PIL images (so the trainer must keep unused columns,
    see :func:`training_args`).
    """
    from datasets import Dataset

    if not rows:
        raise ValueError("no training rows")
    images = [r["images"] for r in rows]
    ds = Dataset.from_dict({"messages": [r["messages"] for r in rows], "row": list(range(len(rows)))})

    def fetch(batch: dict) -> dict:
        return {"messages": batch["messages"], "images": [images[i] for i in batch["row"]]}

    return ds.with_transform(fetch)


# ----------------------------------------------------------------------------- training
def training_args(settings: dict, seed: int, output_dir: str | Path, max_steps: int | None = None):
    """``trl.SFTConfig`` of one stage (see the module docstring)."""
    import torch
    from trl import SFTConfig

    cuda = torch.cuda.is_available()
    bf16 = bool(cuda and torch.cuda.is_bf16_supported())
    gc = bool(settings.get("gradient_checkpointing", False))
    kw = dict(
        output_dir=str(output_dir), num_train_epochs=float(settings["epochs"]),
        learning_rate=float(settings["lr"]), per_device_train_batch_size=int(settings["batch_size"]),
        gradient_accumulation_steps=1, weight_decay=float(settings.get("weight_decay") or 0.0),
        warmup_steps=float(settings.get("warmup_ratio") or 0.0), lr_scheduler_type="cosine",
        optim="adamw_torch", max_grad_norm=1.0,
        bf16=bf16, fp16=False, use_cpu=not cuda,
        activation_checkpointing=gc,  # transformers >= 5.23 name of gradient checkpointing
        activation_checkpointing_kwargs={"use_reentrant": False} if gc else None,
        max_length=None, assistant_only_loss=True, packing=False, padding_free=False,
        logging_strategy="steps", logging_steps=1, logging_first_step=True,
        save_strategy="no", eval_strategy="no", report_to=[], disable_tqdm=True,
        seed=int(seed), data_seed=int(seed), dataloader_num_workers=0,
        dataloader_pin_memory=False, dataloader_drop_last=False, push_to_hub=False,
        remove_unused_columns=False,  # rows carry exactly what the collator reads (to_dataset)
    )
    if max_steps is not None:
        kw["max_steps"] = int(max_steps)
    return SFTConfig(**kw)


_TRAINER = None


def trainer_class():
    """``SFTTrainer`` that adds the MoE load-balancing loss to the training loss (created lazily)."""
    global _TRAINER
    if _TRAINER is None:
        from trl import SFTTrainer

        from socialnav_moe.model.moe import collect_aux_loss

        class VLMTrainer(SFTTrainer):
            def compute_loss(self, model, inputs, return_outputs=False, num_items_in_batch=None):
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


LOGGED_KEYS = ("loss", "grad_norm", "learning_rate", "mean_token_accuracy", "aux_loss")


def metric_logger(ml=None, flush_every: int = 100):
    """A ``TrainerCallback`` keeping ``(step, loss)`` and sending per-step metrics to MLflow."""
    from transformers import TrainerCallback

    class MetricLogger(TrainerCallback):
        KEYS = LOGGED_KEYS

        def __init__(self):
            self.ml, self.losses, self.pending = ml, [], []

        def on_log(self, args, state, control, logs=None, **kwargs):
            if not logs or "loss" not in logs:
                return
            step = int(state.global_step)
            self.losses.append((step, float(logs["loss"])))
            ts = int(time.time() * 1000)
            for k in self.KEYS:
                if k in logs and logs[k] is not None:
                    self.pending.append((k, float(logs[k]), ts, step))
            if len(self.pending) >= flush_every:
                self.flush()

        def on_train_end(self, args, state, control, **kwargs):
            self.flush()

        def flush(self):
            if self.ml is None or not self.pending:
                self.pending = []
                return
            from mlflow.entities import Metric

            run = self.ml.active_run()
            metrics = [Metric(k, v, ts, s) for k, v, ts, s in self.pending]
            client = self.ml.tracking.MlflowClient()
            for i in range(0, len(metrics), 1000):
                client.log_batch(run.info.run_id, metrics=metrics[i:i + 1000])
            self.pending = []

    return MetricLogger()


def train(model, processor, rows: list[dict], settings: dict, seed: int, *, ml=None,
          timer: Timer | None = None, max_steps: int | None = None) -> list[tuple[int, float]]:
    """Train ``model`` in place on ``rows`` with the stage ``settings``; return ``(step, loss)``.

    Parameters with ``requires_grad=False`` are left out of the optimiser (bitwise unchanged).
    """
    from transformers import PrinterCallback, set_seed

    quiet()
    timer = timer or Timer(since_process_start=False)
    dataset = to_dataset(rows)
    timer.mark("data")
    set_seed(int(seed))
    work = tempfile.mkdtemp(prefix="socialnav-trainer-")
    try:
        args = training_args(settings, seed, work, max_steps)
        logger = metric_logger(ml)
        trainer = trainer_class()(model=model, args=args, train_dataset=dataset,
                                  processing_class=processor, callbacks=[logger])
        trainer.remove_callback(PrinterCallback)  # the loss goes to MLflow, not stdout
        timer.mark("start")
        trainer.train()
        timer.mark("steps")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    model.eval()
    return logger.losses


def image_mean_std(vision: str):
    """The normalisation the tiny towers were pretrained with (shared with the VLM processor)."""
    from socialnav_moe.train.pretrain_vision import IMAGE_MEAN_STD

    mean, std = IMAGE_MEAN_STD[vision]
    return list(mean), list(std)
