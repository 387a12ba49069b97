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

The tower is then judged by a linear probe: multinomial logistic regression on its frozen
pooled features of the fine-tuning train images, predicting the annotated action (direction x
speed, 18-way, and direction, 6-way), scored on the test images, beside the same probe on the
same architecture at its random initialisation (same seed) and the constant majority answer.

Outputs of ``main`` (one folder, written atomically): ``tower/`` (the tower only), ``loss.csv``
(step, loss) and ``probe.json``: the training metrics (``final_loss`` = mean loss of the last 5%
of steps; ``seconds`` wall and ``cpu_seconds`` of the training loop), the headline probe
accuracies (``probe_*``, ``random_tower_probe_*``, ``constant_answer_accuracy`` = the train
majority action on test), ``*_acceptable_rate`` (share of test predictions among the scene's
acceptable actions), ``corpus_probe_*`` (the same probe fitted on 4,000 labelled corpus scenes,
scored on the test images and, ``*_heldout_*``, on 1,000 held-out corpus scenes),
``by_features`` (every feature kind) and the image normalisation.

The caption encoder reads only the scene captions (never the annotated action), as a
published encoder knows nothing of the robot's task.

Public API: :data:`IMAGE_MEAN_STD` / :func:`normalize_images` (the one image preprocessing the
VLM must share), :func:`build_tower`, :func:`load_tower`, :func:`tower_features`,
:func:`pretrain` (pure: returns the tower, a metrics dict and the (step, loss) list, for the
tracking hook), :func:`load_corpus`, :func:`load_probe_split`, :func:`linear_probe`,
:func:`probe_report`, :func:`write_outputs`, and the CLI handler :func:`main`.
"""

from __future__ import annotations

import csv
import json
import math
import re
import sys
import time
from collections import Counter
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch import nn

from socialnav_moe import config, io
from socialnav_moe.errors import InputError
from socialnav_moe.train.losses_contrastive import (CLIP_INIT_LOGIT_SCALE, CLIP_MAX_LOGIT_SCALE,
                                                    SIGLIP_INIT_BIAS, SIGLIP_INIT_T_PRIME,
                                                    clip_infonce_loss, siglip_sigmoid_loss)

VISIONS = ("siglip", "clip")

# The image normalisation of each encoder family: uint8 -> [0, 1] -> (x - mean) / std.
# SigLIP's processor uses 0.5/0.5 (pixels in [-1, 1]); CLIP's the OpenAI dataset constants.
IMAGE_MEAN_STD: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "siglip": ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5)),
    "clip": ((0.48145466, 0.4578275, 0.40821073), (0.26862954, 0.26130258, 0.27577711)),
}

DIRECTIONS = ("move forward", "slight left", "slight right", "turn left", "turn right", "stop")
SPEEDS = ("slow", "moderate", "fast")
MAX_CAPTION_TOKENS = 96
PROBE_L2_GRID = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)


# ----------------------------------------------------------------------------- images
def normalize_images(images, vision: str) -> torch.Tensor:
    """uint8 images ``N x H x W x 3`` (numpy or torch) -> float32 ``N x 3 x H x W`` pixel
    values, normalised with ``IMAGE_MEAN_STD[vision]``. The VLM's image processor uses this."""
    mean, std = IMAGE_MEAN_STD[vision]
    x = torch.as_tensor(np.ascontiguousarray(images) if isinstance(images, np.ndarray) else images)
    if x.dtype != torch.uint8 or x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f"expected uint8 N x H x W x 3 images, got {tuple(x.shape)} {x.dtype}")
    x = x.permute(0, 3, 1, 2).to(torch.float32).div_(255.0)
    m = torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1)
    s = torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1)
    return (x - m) / s


# ----------------------------------------------------------------------------- tower
def tower_config(vision: str, vcfg: dict):
    """transformers vision config of the tiny tower from the profile's ``model.vision``."""
    from transformers import CLIPVisionConfig, SiglipVisionConfig

    kw = dict(hidden_size=int(vcfg["hidden"]), intermediate_size=int(vcfg["intermediate"]),
              num_hidden_layers=int(vcfg["layers"]), num_attention_heads=int(vcfg["heads"]),
              num_channels=3, image_size=int(vcfg["image_size"]), patch_size=int(vcfg["patch"]))
    if vision == "siglip":
        return SiglipVisionConfig(**kw)
    if vision == "clip":
        return CLIPVisionConfig(projection_dim=int(vcfg["hidden"]), **kw)
    raise ValueError(f"unknown vision tower {vision!r}; expected one of {VISIONS}")


def _tower_class(vision: str):
    from transformers import CLIPVisionModel, SiglipVisionModel

    return {"siglip": SiglipVisionModel, "clip": CLIPVisionModel}[vision]


def build_tower(vision: str, vcfg: dict, seed: int) -> nn.Module:
    """A freshly initialised tower; the same ``seed`` gives the same weights."""
    torch.manual_seed(seed)
    return _tower_class(vision)(tower_config(vision, vcfg))


def load_tower(path: str | Path, vision: str) -> nn.Module:
    """Load a saved tower folder (``<out>/tower``) in eval mode."""
    return _tower_class(vision).from_pretrained(str(path)).eval()


def pooled_embedding(tower: nn.Module, pixel_values: torch.Tensor) -> torch.Tensor:
    """The tower's pooled image vector: SigLIP's attention-pooling head / CLIP's normed CLS."""
    return tower(pixel_values=pixel_values).pooler_output


@torch.no_grad()
def tower_features(tower: nn.Module, images: np.ndarray, vision: str, *,
                   kind: str = "pooled", batch_size: int = 256) -> torch.Tensor:
    """Frozen features of uint8 images: ``"pooled"`` (pooler_output), ``"mean"`` (mean of the
    last hidden state over tokens) or ``"tokens"`` (every token of the last hidden state,
    flattened: what LLaVA's projector sees)."""
    was_training = tower.training
    tower.eval()
    out = []
    for i in range(0, len(images), batch_size):
        o = tower(pixel_values=normalize_images(images[i:i + batch_size], vision))
        if kind == "pooled":
            out.append(o.pooler_output)
        elif kind == "mean":
            out.append(o.last_hidden_state.mean(dim=1))
        elif kind == "tokens":
            out.append(o.last_hidden_state.flatten(1))
        else:
            raise ValueError(f"unknown feature kind {kind!r}")
    tower.train(was_training)
    return torch.cat(out).to(torch.float32)


# ----------------------------------------------------------------------------- captions
_TOKEN_RE = re.compile(r"[a-z0-9]+|[^\sa-z0-9]")


def tokenize(caption: str) -> list[str]:
    """Lower-case word and punctuation tokens."""
    return _TOKEN_RE.findall(caption.lower())


def build_vocab(captions: Sequence[str]) -> dict[str, int]:
    """Word vocabulary of the corpus: 0 = padding, 1 = unknown, then by frequency, then A-Z."""
    counts = Counter(t for c in captions for t in tokenize(c))
    words = sorted(counts, key=lambda w: (-counts[w], w))
    return {"<pad>": 0, "<unk>": 1, **{w: i + 2 for i, w in enumerate(words)}}


def encode_captions(captions: Sequence[str], vocab: dict[str, int],
                    max_len: int | None = None) -> np.ndarray:
    """Token ids ``N x L`` (int64, 0-padded), ``L`` = longest caption capped at ``max_len``."""
    toks = [[vocab.get(t, 1) for t in tokenize(c)] or [1] for c in captions]
    length = min(max(len(t) for t in toks), max_len or MAX_CAPTION_TOKENS)
    ids = np.zeros((len(toks), length), dtype=np.int64)
    for i, t in enumerate(toks):
        t = t[:length]
        ids[i, :len(t)] = t
    return ids


class CaptionEncoder(nn.Module):
    """Small text tower: word + position embeddings, one pre-norm transformer layer,
    masked mean pooling, linear projection into the joint space."""

    def __init__(self, vocab_size: int, max_len: int, hidden: int, out_dim: int):
        super().__init__()
        heads = next(h for h in (max(1, hidden // 16), 4, 2, 1) if hidden % h == 0)
        self.tok = nn.Embedding(vocab_size, hidden, padding_idx=0)
        self.pos = nn.Embedding(max_len, hidden)
        self.layer = nn.TransformerEncoderLayer(hidden, heads, dim_feedforward=4 * hidden,
                                                dropout=0.0, activation="gelu", batch_first=True,
                                                norm_first=True)
        self.norm = nn.LayerNorm(hidden)
        self.proj = nn.Linear(hidden, out_dim, bias=False)

    def forward(self, ids: torch.Tensor) -> torch.Tensor:
        pad = ids == 0
        h = self.tok(ids) + self.pos.weight[: ids.shape[1]]
        h = self.norm(self.layer(h, src_key_padding_mask=pad))
        keep = (~pad).unsqueeze(-1).to(h.dtype)
        return self.proj((h * keep).sum(1) / keep.sum(1).clamp(min=1.0))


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


def pretrain(vision: str, vcfg: dict, pv: dict, images: np.ndarray, captions: Sequence[str],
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
    steps, seed = int(pv["steps"]), int(pv["seed"])
    batch_size = min(int(pv["batch_size"]), n)
    vocab = build_vocab(captions)
    ids = torch.from_numpy(encode_captions(captions, vocab))

    tower = build_tower(vision, vcfg, seed)
    model = ContrastivePair(vision, tower, len(vocab), ids.shape[1], int(pv["caption_hidden"]))
    model.train()
    decay = [p for p in model.parameters() if p.ndim >= 2]
    no_decay = [p for p in model.parameters() if p.ndim < 2]
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": float(pv["weight_decay"])},
                             {"params": no_decay, "weight_decay": 0.0}],
                            lr=float(pv["lr"]), betas=(0.9, 0.98), eps=1e-6)

    losses: list[tuple[int, float]] = []
    every = max(1, steps // 10)
    t0, c0 = time.perf_counter(), time.process_time()
    for step, idx in enumerate(_batches(n, batch_size, steps, seed)):
        for group in opt.param_groups:
            group["lr"] = lr_at(step, steps, float(pv["lr"]))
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


# ----------------------------------------------------------------------------- linear probe
def _standardise(train: torch.Tensor, test: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    mean, std = train.mean(0, keepdim=True), train.std(0, keepdim=True).clamp(min=1e-6)
    return (train - mean) / std, (test - mean) / std


def fit_logistic(x: torch.Tensor, y: torch.Tensor, n_classes: int,
                 l2: float | Sequence[float], weights: torch.Tensor | None = None,
                 max_iter: int = 100) -> tuple[torch.Tensor, torch.Tensor]:
    """Multinomial logistic regression by L-BFGS (float32, zero init: deterministic).

    Fits ``M`` independent models at once (one per entry of ``l2``, each minimising its own
    weighted mean cross entropy + ``l2_m * ||W_m||^2``); ``weights`` (``M x n``, 0/1) picks each
    model's training rows (cross-validation folds). The models share no parameters, so the
    minimum of the summed objective is every model's own minimum.
    Returns W ``M x d x C`` and b ``M x C`` (``M = 1`` for a scalar ``l2``).
    """
    x = x.to(torch.float32)
    l2s = torch.tensor([l2] if isinstance(l2, (int, float)) else list(l2), dtype=torch.float32)
    m = len(l2s)
    weights = torch.ones(m, len(x), dtype=torch.float32) if weights is None else \
        weights.to(torch.float32)
    weights = weights / weights.sum(1, keepdim=True).clamp(min=1.0)
    w = torch.zeros(m, x.shape[1], n_classes, dtype=torch.float32, requires_grad=True)
    b = torch.zeros(m, 1, n_classes, dtype=torch.float32, requires_grad=True)
    opt = torch.optim.LBFGS([w, b], lr=1.0, max_iter=max_iter, history_size=20,
                            tolerance_grad=1e-9, tolerance_change=1e-12,
                            line_search_fn="strong_wolfe")
    onehot = nn.functional.one_hot(y, n_classes).to(torch.float32).unsqueeze(0)   # 1 x n x C

    def closure():  # loss and its exact gradient, without autograd (a few times faster)
        with torch.no_grad():
            logits = torch.einsum("nd,mdc->mnc", x, w) + b                # M x n x C
            logp = logits.log_softmax(-1)
            loss = (-(weights.unsqueeze(-1) * onehot * logp).sum()
                    + (l2s * (w * w).sum((1, 2))).sum())
            g = weights.unsqueeze(-1) * (logp.exp() - onehot)               # d loss / d logits
            gw = torch.einsum("nd,mnc->mdc", x, g) + 2.0 * l2s.view(-1, 1, 1) * w
            w.grad = gw.contiguous()  # L-BFGS flattens the gradients with .view
            b.grad = g.sum(1, keepdim=True).contiguous()
        return loss

    opt.step(closure)
    return w.detach(), b.detach().squeeze(1)


def _accuracy(w: torch.Tensor, b: torch.Tensor, x: torch.Tensor, y: torch.Tensor) -> float:
    """Accuracy of one fitted model (``w`` d x C, ``b`` C)."""
    return float(((x.to(w.dtype) @ w + b).argmax(1) == y).to(torch.float64).mean())


def linear_probe(train_x: torch.Tensor, train_y: torch.Tensor, test_x: torch.Tensor,
                 test_y: torch.Tensor, n_classes: int, *, folds: int = 5, seed: int = 0,
                 l2_grid: Sequence[float] = PROBE_L2_GRID) -> dict:
    """Standardise on train, choose the L2 strength by k-fold cross-validation on train
    (ties: the stronger), refit on all of train, score on test."""
    train_x, test_x = _standardise(train_x.to(torch.float64), test_x.to(torch.float64))
    train_x, test_x = train_x.to(torch.float32), test_x.to(torch.float32)
    n = len(train_x)
    fold_of = torch.from_numpy(np.random.default_rng(seed).permutation(n) % max(2, min(folds, n)))
    k = int(fold_of.max()) + 1
    grid = [float(v) for v in l2_grid]
    l2s = [v for v in grid for _ in range(k)]
    train_mask = torch.stack([fold_of != f for v in grid for f in range(k)])
    w, b = fit_logistic(train_x, train_y, n_classes, l2s, weights=train_mask)
    pred = (torch.einsum("nd,mdc->mnc", train_x, w) + b.unsqueeze(1)).argmax(-1)   # M x n
    correct = ((pred == train_y) & ~train_mask).sum(1).view(len(grid), k).sum(1)
    cv = (correct.to(torch.float64) / n).tolist()
    best_acc, best_l2 = max(zip(cv, grid))
    w, b = fit_logistic(train_x, train_y, n_classes, best_l2)
    return {"accuracy": _accuracy(w[0], b[0], test_x, test_y),
            "train_accuracy": _accuracy(w[0], b[0], train_x, train_y),
            "l2": best_l2, "cv_accuracy": best_acc,
            "predictions": (test_x @ w[0] + b[0]).argmax(1).tolist()}


class ProbeSplit(NamedTuple):
    images: np.ndarray      # uint8 N x H x W x 3
    action: torch.Tensor    # direction * len(SPEEDS) + speed, 18-way
    direction: torch.Tensor  # 6-way
    acceptable: list | None = None  # per image, the set of acceptable action ids (meta.acceptable)


def action_id(direction: str, speed: str) -> int:
    """The 18-way action class: ``DIRECTIONS.index(direction) * 3 + SPEEDS.index(speed)``."""
    return DIRECTIONS.index(direction) * len(SPEEDS) + SPEEDS.index(speed)


def _acceptable_rate(predictions: list, acceptable: list | None) -> float | None:
    if acceptable is None:
        return None
    return float(np.mean([p in ok for p, ok in zip(predictions, acceptable)]))


def probe_report(tower: nn.Module, random_tower: nn.Module, vision: str, train: ProbeSplit,
                 test: ProbeSplit, *, kinds: Sequence[str] = ("pooled", "mean"),
                 corpus: tuple[ProbeSplit, ProbeSplit] | None = None) -> dict:
    """Probe accuracies of the pretrained and the random tower, and the constant answer.

    The headline keys use the first feature kind (``pooled``: what the objective trains);
    ``by_features`` holds every kind (``mean``: mean of the patch tokens LLaVA's projector
    sees). ``acceptable_rate``: share of test predictions among the scene's acceptable actions
    (where the records carry ``meta.acceptable``). With ``corpus`` = (train, held-out) labelled
    corpus scenes, the probe is also fitted on those many more scenes (L2 chosen on 3 folds)
    and scored on the test images (``corpus_probe_*``) and on the held-out corpus scenes
    (``corpus_probe_heldout_*``, a low-variance measure of what the features hold).
    """
    out: dict = {}
    if corpus is not None:
        ctrain, cheld = corpus
        for name, t in (("corpus_probe", tower), ("random_tower_corpus_probe", random_tower)):
            ftr = tower_features(t, ctrain.images, vision, kind=kinds[0])
            fev = torch.cat([tower_features(t, test.images, vision, kind=kinds[0]),
                             tower_features(t, cheld.images, vision, kind=kinds[0])])
            m = len(test.action)
            for task, n_cls in (("action", len(DIRECTIONS) * len(SPEEDS)),
                                ("direction", len(DIRECTIONS))):
                y = torch.cat([getattr(test, task), getattr(cheld, task)])
                r = linear_probe(ftr, getattr(ctrain, task), fev, y, n_cls, folds=3)
                pred = torch.tensor(r["predictions"])
                out[f"{name}_{task}_accuracy"] = float((pred[:m] == y[:m]).double().mean())
                out[f"{name}_heldout_{task}_accuracy"] = float((pred[m:] == y[m:]).double().mean())
                if task == "action":
                    out[f"{name}_acceptable_rate"] = _acceptable_rate(r["predictions"][:m],
                                                                      test.acceptable)
        out["n_corpus_probe_train"] = len(ctrain.action)
        out["n_corpus_probe_heldout"] = len(cheld.action)
    by: dict[str, dict] = {}
    for kind in kinds:
        for name, t in (("pretrained", tower), ("random", random_tower)):
            ftr = tower_features(t, train.images, vision, kind=kind)
            fte = tower_features(t, test.images, vision, kind=kind)
            act = linear_probe(ftr, train.action, fte, test.action, len(DIRECTIONS) * len(SPEEDS))
            act["acceptable_rate"] = _acceptable_rate(act.pop("predictions"), test.acceptable)
            drc = linear_probe(ftr, train.direction, fte, test.direction, len(DIRECTIONS))
            drc.pop("predictions")
            by.setdefault(kind, {})[name] = {"action": act, "direction": drc}
    majority_action = Counter(train.action.tolist()).most_common(1)[0][0]
    majority_dir = Counter(train.direction.tolist()).most_common(1)[0][0]
    head = by[kinds[0]]
    return {
        "probe_acceptable_rate": head["pretrained"]["action"]["acceptable_rate"],
        "random_tower_probe_acceptable_rate": head["random"]["action"]["acceptable_rate"],
        "constant_acceptable_rate": _acceptable_rate([majority_action] * len(test.action),
                                                     test.acceptable),
        "probe_features": kinds[0],
        "probe_action_accuracy": head["pretrained"]["action"]["accuracy"],
        "probe_direction_accuracy": head["pretrained"]["direction"]["accuracy"],
        "random_tower_probe_action_accuracy": head["random"]["action"]["accuracy"],
        "random_tower_probe_direction_accuracy": head["random"]["direction"]["accuracy"],
        "constant_answer_accuracy": float((test.action == majority_action).double().mean()),
        "constant_direction_accuracy": float((test.direction == majority_dir).double().mean()),
        "n_probe_train": len(train.action), "n_probe_test": len(test.action),
        "by_features": by,
        **out,
    }


# ----------------------------------------------------------------------------- inputs
class Corpus(NamedTuple):
    images: np.ndarray            # uint8 N x H x W x 3
    captions: list                # N strings
    actions: list | None          # N (direction, speed) where every line has an "action"


def load_corpus(folder: str | Path, image_size: int | None = None) -> Corpus:
    """``images.npy`` (uint8 N x H x W x 3) and the ``caption`` (and ``action``, if every line
    has a valid one) of each ``captions.jsonl`` line."""
    folder = Path(folder)
    npy, jsonl = folder / "images.npy", folder / "captions.jsonl"
    try:
        images = np.load(npy)
    except (OSError, ValueError) as exc:
        raise InputError(npy, f"cannot read images: {exc}".splitlines()[0]) from None
    if images.dtype != np.uint8 or images.ndim != 4 or images.shape[-1] != 3:
        raise InputError(npy, f"expected uint8 N x H x W x 3, got {images.dtype} {images.shape}")
    if image_size is not None and images.shape[1:3] != (image_size, image_size):
        raise InputError(npy, f"images are {images.shape[1]}x{images.shape[2]}, the profile's "
                              f"tower takes {image_size}x{image_size}")
    captions, actions = [], []
    try:
        lines = jsonl.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(jsonl, f"cannot read captions: {exc}".splitlines()[0]) from None
    for i, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            cap = rec["caption"]
        except (json.JSONDecodeError, KeyError, TypeError):
            raise InputError(jsonl, "expected a JSON object with a \"caption\"",
                             record=f"line {i}") from None
        if not isinstance(cap, str) or not cap.strip():
            raise InputError(jsonl, "caption must be a non-empty string", record=f"line {i}")
        captions.append(cap)
        act = rec.get("action")
        ok = isinstance(act, dict) and act.get("direction") in DIRECTIONS \
            and act.get("speed") in SPEEDS
        actions.append((act["direction"], act["speed"]) if ok else None)
    if len(captions) != len(images):
        raise InputError(jsonl, f"{len(captions)} captions for {len(images)} images in {npy.name}")
    return Corpus(images, captions, None if None in actions else actions)


def corpus_probe_splits(corpus: Corpus, n_train: int = 4000, n_heldout: int = 1000
                        ) -> tuple[ProbeSplit, ProbeSplit] | None:
    """Labelled corpus scenes for a larger probe: (train, held-out) from the end of the corpus
    (``n_train`` then the last ``n_heldout``; a small corpus is split 80/20). None if the
    corpus has no actions. The captions these scenes were pretrained with never name the action.
    """
    if corpus.actions is None or len(corpus.actions) < 10:
        return None
    n = len(corpus.actions)
    if n < n_train + n_heldout:
        n_heldout = max(2, n // 5)
        n_train = n - n_heldout

    def split(lo: int, hi: int) -> ProbeSplit:
        acts = corpus.actions[lo:hi]
        return ProbeSplit(corpus.images[lo:hi], torch.tensor([action_id(d, s) for d, s in acts]),
                          torch.tensor([DIRECTIONS.index(d) for d, _ in acts]))

    return split(n - n_heldout - n_train, n - n_heldout), split(n - n_heldout, n)


def load_probe_split(data_dir: str | Path, split: str, image_size: int,
                     cfg: dict | None = None) -> ProbeSplit:
    """Images and annotated actions of ``<data_dir>/<split>.jsonl`` (read and validated by
    ``data.snei.load_dataset``); images are resized (bicubic) if not ``image_size`` square."""
    from PIL import Image

    from socialnav_moe.data import snei

    data_dir = Path(data_dir)
    jsonl, images_dir = data_dir / f"{split}.jsonl", data_dir / "images"
    records = snei.load_dataset(jsonl, images_dir, config.action_question_regex(cfg))
    if not records:
        raise InputError(jsonl, "no records")
    imgs, action, direction, acceptable = [], [], [], []
    for rec in records:
        act = (rec.get("meta") or {}).get("action")
        if not isinstance(act, dict) or act.get("direction") not in DIRECTIONS \
                or act.get("speed") not in SPEEDS:
            raise InputError(jsonl, f"meta.action must be {{direction in {list(DIRECTIONS)}, "
                                    f"speed in {list(SPEEDS)}}}, got {act!r}", record=rec["id"])
        with Image.open(images_dir / rec["image"]) as im:
            im = im.convert("RGB")
            if im.size != (image_size, image_size):
                im = im.resize((image_size, image_size), Image.BICUBIC)
            imgs.append(np.asarray(im, dtype=np.uint8))
        direction.append(DIRECTIONS.index(act["direction"]))
        action.append(action_id(act["direction"], act["speed"]))
        ok = rec["meta"].get("acceptable")
        try:
            acceptable.append({action_id(d, s) for d, s in ok} if ok is not None else None)
        except (TypeError, ValueError):
            raise InputError(jsonl, f"meta.acceptable must be [[direction, speed], ...], got "
                                    f"{ok!r}", record=rec["id"]) from None
    if any(a is None for a in acceptable):
        acceptable = None
    return ProbeSplit(np.stack(imgs), torch.tensor(action), torch.tensor(direction), acceptable)


# ----------------------------------------------------------------------------- CLI
def write_outputs(out: str | Path, result: PretrainResult, probe: dict) -> dict:
    """Write ``tower/``, ``probe.json`` and ``loss.csv`` into ``out`` atomically."""
    report = {**result.metrics, **probe,
              "image_mean": list(IMAGE_MEAN_STD[result.metrics["vision"]][0]),
              "image_std": list(IMAGE_MEAN_STD[result.metrics["vision"]][1])}
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()  # no "Writing model shards" bar in the stage's log
    with io.atomic_path(out, is_dir=True) as tmp:
        result.tower.save_pretrained(str(tmp / "tower"))
        if not (tmp / "tower" / "model.safetensors").is_file():
            raise RuntimeError("save_pretrained wrote no model.safetensors")
        (tmp / "probe.json").write_text(json.dumps(report, indent=2, sort_keys=True) + "\n",
                                        encoding="utf-8")
        with open(tmp / "loss.csv", "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(["step", "loss"])
            w.writerows((s, f"{l:.6f}") for s, l in result.losses)
    return report


def main(args) -> int:
    cfg = config.load(args.config)
    s = config.profile_settings(cfg, args.profile)
    vcfg, pv = s["model"].get("vision"), s.get("pretrain_vision")
    if vcfg is None or pv is None:
        raise InputError(args.config, "pretrain-vision needs model.vision and pretrain_vision "
                                      "(smoke/tiny profiles; the paper profile uses checkpoints)",
                         record=f"profiles.{args.profile or cfg['profile']}")
    size = int(vcfg["image_size"])
    corpus = load_corpus(args.corpus, size)
    train = load_probe_split(args.data, "train", size, cfg)
    test = load_probe_split(args.data, "test", size, cfg)
    result = pretrain(args.vision, vcfg, pv, corpus.images, corpus.captions)
    random_tower = build_tower(args.vision, vcfg, int(pv["seed"])).eval()
    t0 = time.perf_counter()
    probe = probe_report(result.tower, random_tower, args.vision, train, test,
                         corpus=corpus_probe_splits(corpus))
    probe["probe_seconds"] = round(time.perf_counter() - t0, 2)
    report = write_outputs(args.out, result, probe)
    print(f"pretrain-vision {args.vision}: {report['steps']} steps in {report['seconds']}s, "
          f"final loss {report['final_loss']:.4f}; probe action accuracy "
          f"{report['probe_action_accuracy']:.3f} (random tower "
          f"{report['random_tower_probe_action_accuracy']:.3f}, constant "
          f"{report['constant_answer_accuracy']:.3f}); wrote {args.out}", file=sys.stderr)
    return 0
