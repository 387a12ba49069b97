"""Pretrain a tiny vision tower by its own published objective (smoke/tiny profiles).

The paper freezes a *pretrained* SigLIP (or CLIP) encoder. The smoke/tiny profiles cannot
download one, so each tiny tower is pretrained here, on a separate corpus of generated scenes
with captions, against a small caption encoder:

* ``siglip``: ``SiglipVisionModel``; image embedding = its attention-pooling head
  (``pooler_output``) -> linear projection; pairwise sigmoid loss with learnable temperature
  t' (init log 10) and bias b (init -10) (Zhai et al. 2023).
* ``clip``: ``CLIPVisionModel``; image embedding = the post-layer-normed CLS token
  (``pooler_output``) -> linear projection; symmetric InfoNCE with a learnable logit scale
  (init log(1/0.07), clamped at log 100) (Radford et al. 2021).

The projection heads and the caption encoder are training scaffolding: only the tower is saved
(``tower/``, safetensors, loadable by ``<Siglip|CLIP>VisionModel.from_pretrained``).

The tower is then judged by a linear probe (:mod:`socialnav_moe.train.vision.probe`): multinomial
logistic regression on its frozen pooled features of the fine-tuning train images, predicting
the annotated action (direction x speed, 18-way, and direction, 6-way), scored on the
validation images (the test images are the report's), beside the same probe on the same
architecture at its random initialisation (same seed) and the constant majority answer.

Outputs of ``main`` (one folder, written atomically): ``tower/`` (the tower only), ``loss.csv``
(step, loss) and ``probe.json``: the training metrics (``final_loss`` = mean loss of the last 5%
of steps; the timings, ``seconds`` wall and ``cpu_seconds`` of the training loop and
``probe_seconds``, go to MLflow and the log only, so that a rebuild is byte-identical), the headline probe
accuracies (``probe_*``, ``random_tower_probe_*``, ``constant_answer_accuracy`` = the train
majority action on validation), ``*_acceptable_rate`` (share of validation predictions among the scene's
acceptable actions), ``corpus_probe_*`` (the same probe fitted on 4,000 labelled corpus scenes,
scored on the validation images and, ``*_heldout_*``, on 1,000 held-out corpus scenes),
``by_features`` (every feature kind) and the image normalisation.

The caption encoder (:mod:`socialnav_moe.train.vision.caption_encoder`) reads only the scene captions
(never the annotated action), as a published encoder knows nothing of the robot's task.

:func:`pretrain` (pure: returns the tower, a metrics dict and the (step, loss) list, for the
tracking hook), :func:`write_outputs` and the CLI handler :func:`main`. The tower, the caption
encoder, the corpus reader and the probe are defined in :mod:`~socialnav_moe.train.vision.tower`,
:mod:`~socialnav_moe.train.vision.caption_encoder`, :mod:`~socialnav_moe.train.vision.corpus`
and :mod:`~socialnav_moe.train.vision.probe`.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import sys
import time
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch import nn

from socialnav_moe import io
from socialnav_moe.data.records import held_out_split
from socialnav_moe.errors import InputError
from socialnav_moe.settings import PretrainVisionSettings, VisionSizes
from socialnav_moe.train.vision.caption_encoder import CaptionEncoder, build_vocab, encode_captions
from socialnav_moe.train.vision.corpus import load_corpus
from socialnav_moe.train.vision.losses import (
    CLIP_INIT_LOGIT_SCALE,
    CLIP_MAX_LOGIT_SCALE,
    SIGLIP_INIT_BIAS,
    SIGLIP_INIT_T_PRIME,
    clip_infonce_loss,
    siglip_sigmoid_loss,
)
from socialnav_moe.train.vision.probe import corpus_probe_splits, load_probe_split, probe_report
from socialnav_moe.train.vision.tower import IMAGE_MEAN_STD, VISIONS, build_tower, normalize_images, pooled_embedding


# ----------------------------------------------------------------------------- objective
class ContrastivePair(nn.Module):
    """Tower + image projection + caption encoder + the objective's learnable scalars."""

    def __init__(self, vision: str, tower: nn.Module, vocab_size: int, max_len: int,
                 caption_hidden: int):
        super().__init__()
        self.vision = vision
        self.tower = tower
        self.img_proj = nn.Linear(tower.config.hidden_size, caption_hidden, bias=False)
        self.text = CaptionEncoder(vocab_size, max_len, caption_hidden, caption_hidden)
        if vision == "siglip":
            self.t_prime = nn.Parameter(torch.tensor(SIGLIP_INIT_T_PRIME))
            self.bias = nn.Parameter(torch.tensor(SIGLIP_INIT_BIAS))
        else:
            self.logit_scale = nn.Parameter(torch.tensor(CLIP_INIT_LOGIT_SCALE))

    def forward(self, pixel_values: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        img = self.img_proj(pooled_embedding(self.tower, pixel_values))
        txt = self.text(ids)
        if self.vision == "siglip":
            return siglip_sigmoid_loss(img, txt, self.t_prime, self.bias)
        return clip_infonce_loss(img, txt, self.logit_scale.clamp(max=CLIP_MAX_LOGIT_SCALE))


# ----------------------------------------------------------------------------- training
class PretrainResult(NamedTuple):
    tower: nn.Module
    metrics: dict
    losses: list  # [(step, loss)], step from 1


def lr_at(step: int, steps: int, lr: float) -> float:
    """Linear warm-up over the first 5% of steps (at least 1), then cosine decay to 0."""
    warm = max(1, steps // 20)
    if step < warm:
        return lr * (step + 1) / warm
    progress = (step - warm) / max(1, steps - warm)
    return lr * 0.5 * (1.0 + math.cos(math.pi * progress))


def _batches(n: int, batch_size: int, steps: int, seed: int):
    """Deterministic batch indices: a fresh permutation of the corpus per epoch."""
    rng = np.random.default_rng(seed)
    order, pos = rng.permutation(n), 0
    for _ in range(steps):
        if pos + batch_size > n:
            order, pos = rng.permutation(n), 0
        yield np.sort(order[pos:pos + batch_size])
        pos += batch_size


def pretrain(vision: str, vcfg: VisionSizes, pv: PretrainVisionSettings, images: np.ndarray, captions: Sequence[str],
             *, log=sys.stderr) -> PretrainResult:
    """Pretrain a tower on ``images`` (uint8 N x H x W x 3) and their ``captions``.

    ``vcfg`` is the profile's ``model.vision``, ``pv`` its ``pretrain_vision`` block. Pure up to
    the progress lines written to ``log`` (``None``: silent); the thread count is the caller's.
    Returns the trained tower (eval mode), metrics and the per-step losses.
    """
    if vision not in VISIONS:
        raise ValueError(f"unknown vision tower {vision!r}; expected one of {VISIONS}")
    n = len(images)
    if n < 2 or n != len(captions):
        raise ValueError(f"need >= 2 images with one caption each, got {n} and {len(captions)}")
    steps, seed = pv.steps, pv.seed
    batch_size = min(pv.batch_size, n)
    vocab = build_vocab(captions)
    ids = torch.from_numpy(encode_captions(captions, vocab))

    tower = build_tower(vision, vcfg, seed)
    model = ContrastivePair(vision, tower, len(vocab), ids.shape[1], pv.caption_hidden)
    model.train()
    decay = [p for p in model.parameters() if p.ndim >= 2]
    no_decay = [p for p in model.parameters() if p.ndim < 2]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": pv.weight_decay},
                             {"params": no_decay, "weight_decay": 0.0}],
                            lr=pv.lr, betas=(0.9, 0.98), eps=1e-6)

    losses: list[tuple[int, float]] = []
    every = max(1, steps // 10)
    t0, c0 = time.perf_counter(), time.process_time()
    for step, idx in enumerate(_batches(n, batch_size, steps, seed)):
        for group in opt.param_groups:
            group["lr"] = lr_at(step, steps, pv.lr)
        batch_ids = ids[idx]
        batch_ids = batch_ids[:, : int((batch_ids != 0).sum(1).max())]  # trim common padding
        loss = model(normalize_images(images[idx], vision), batch_ids)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        losses.append((step + 1, float(loss.detach())))
        if log is not None and ((step + 1) % every == 0 or step + 1 == steps):
            print(f"pretrain-vision {vision}: step {step + 1}/{steps} loss {losses[-1][1]:.4f} "
                  f"elapsed {time.perf_counter() - t0:.1f}s", file=log, flush=True)
    seconds, cpu_seconds = time.perf_counter() - t0, time.process_time() - c0

    tail = [l for _, l in losses[-max(1, steps // 20):]]
    metrics = {"vision": vision, "steps": steps, "batch_size": batch_size, "corpus_size": n,
               "vocab_size": len(vocab), "seconds": round(seconds, 2),
               "cpu_seconds": round(cpu_seconds, 2),
               "initial_loss": losses[0][1], "final_loss": float(np.mean(tail)),
               "tower_parameters": sum(p.numel() for p in tower.parameters()),
               "threads": torch.get_num_threads()}
    if vision == "siglip":
        metrics.update(temperature=float(model.t_prime.detach().exp()),
                       bias=float(model.bias.detach()))
    else:
        scale = model.logit_scale.detach().clamp(max=CLIP_MAX_LOGIT_SCALE).exp()
        metrics.update(logit_scale=float(scale))
    return PretrainResult(tower.eval(), metrics, losses)

# ----------------------------------------------------------------------------- CLI
TIMINGS = ("seconds", "cpu_seconds", "probe_seconds")   # logged, not written into probe.json


def write_outputs(out: str | Path, result: PretrainResult, probe: dict) -> dict:
    """Write ``tower/``, ``probe.json`` and ``loss.csv`` into ``out`` atomically."""
    report = {**result.metrics, **probe,
              "image_mean": list(IMAGE_MEAN_STD[result.metrics["vision"]][0]),
              "image_std": list(IMAGE_MEAN_STD[result.metrics["vision"]][1])}
    saved = {k: v for k, v in report.items() if k not in TIMINGS}
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()  # no "Writing model shards" bar in the stage's log
    with io.atomic_path(out, is_dir=True) as tmp:
        result.tower.save_pretrained(str(tmp / "tower"))
        if not (tmp / "tower" / "model.safetensors").is_file():
            raise RuntimeError("save_pretrained wrote no model.safetensors")
        (tmp / "probe.json").write_text(json.dumps(saved, indent=2, sort_keys=True) + "\n",
                                        encoding="utf-8")
        with open(tmp / "loss.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["step", "loss"])
            w.writerows((s, f"{l:.6f}") for s, l in result.losses)
    return report


def log_losses(ml, losses, every: int = 1) -> None:
    """The (step, loss) curve as the MLflow metric ``loss``, in batches."""
    from mlflow.entities import Metric

    ts = int(time.time() * 1000)
    metrics = [Metric("loss", float(l), ts, int(s)) for s, l in losses[::every]]
    client, run = ml.tracking.MlflowClient(), ml.active_run()
    for i in range(0, len(metrics), 1000):
        client.log_batch(run.info.run_id, metrics=metrics[i:i + 1000])


def main(args, ctx) -> int:
    vcfg, pv = ctx.settings.model.vision, ctx.settings.pretrain_vision
    if vcfg is None or pv is None:
        raise InputError(ctx.config_file, "pretrain-vision needs model.vision and pretrain_vision "
                                          "(smoke/tiny profiles; the paper profile uses checkpoints)",
                         record=f"profiles.{ctx.profile}")
    size = vcfg.image_size
    corpus = load_corpus(args.corpus, size)
    train = load_probe_split(args.data, "train", size, ctx.action_regex)
    test = load_probe_split(args.data, held_out_split(args.data), size, ctx.action_regex)  # val: not the report's
    result = pretrain(args.vision, vcfg, pv, corpus.images, corpus.captions)
    random_tower = build_tower(args.vision, vcfg, pv.seed).eval()
    t0 = time.perf_counter()
    probe = probe_report(result.tower, random_tower, args.vision, train, test,
                         corpus=corpus_probe_splits(corpus))
    probe["probe_seconds"] = round(time.perf_counter() - t0, 2)
    report = write_outputs(args.out, result, probe)
    from socialnav_moe import tracking

    with tracking.run("pretrain_vision", ctx.profile, params={**dataclasses.asdict(pv), "vision": args.vision},
                      recipe=args.vision) as ml:
        ml.log_metrics({k: float(v) for k, v in report.items()
                        if isinstance(v, (int, float)) and not isinstance(v, bool)})
        log_losses(ml, result.losses)
    print(f"pretrain-vision {args.vision}: {report['steps']} steps in {report['seconds']}s, "
          f"final loss {report['final_loss']:.4f}; probe action accuracy "
          f"{report['probe_action_accuracy']:.3f} (random tower "
          f"{report['random_tower_probe_action_accuracy']:.3f}, constant "
          f"{report['constant_answer_accuracy']:.3f}); wrote {args.out}", file=sys.stderr)
    return 0
