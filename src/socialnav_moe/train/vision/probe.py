"""The linear probe that judges a pretrained tiny vision tower.

Multinomial logistic regression on the tower's frozen pooled features of the fine-tuning train
images, predicting the annotated action (direction x speed, 18-way, and direction, 6-way),
scored on held-out images (the validation split), beside the same probe on the same architecture at its random
initialisation (same seed) and the constant majority answer (:func:`probe_report`);
optionally also fitted on many more labelled corpus scenes (:func:`corpus_probe_splits`).


"""

from __future__ import annotations

import re
from collections import Counter
from pathlib import Path
from typing import NamedTuple, Sequence

import numpy as np
import torch
from torch import nn

from socialnav_moe import imaging
from socialnav_moe.data.scene_model import DIRECTIONS, SPEEDS
from socialnav_moe.errors import InputError
from socialnav_moe.train.vision.corpus import Corpus
from socialnav_moe.train.vision.tower import tower_features

PROBE_L2_GRID = (1e-4, 1e-3, 1e-2, 1e-1, 1.0)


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


# ----------------------------------------------------------------------------- report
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


# ----------------------------------------------------------------------------- probe data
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
                     action_re: re.Pattern | None = None) -> ProbeSplit:
    """Images and annotated actions of ``<data_dir>/<split>.jsonl`` (read and validated by
    ``data.snei.load_dataset``); images are resized (bicubic) if not ``image_size`` square."""
    from PIL import Image

    from socialnav_moe.data import snei

    data_dir = Path(data_dir)
    jsonl, images_dir = data_dir / f"{split}.jsonl", data_dir / "images"
    records = snei.load_dataset(jsonl, images_dir, action_re)
    if not records:
        raise InputError(jsonl, "no records")
    imgs, action, direction, acceptable = [], [], [], []
    for rec in records:
        act = (rec.get("meta") or {}).get("action")
        if not isinstance(act, dict) or act.get("direction") not in DIRECTIONS \
                or act.get("speed") not in SPEEDS:
            raise InputError(jsonl, f"meta.action must be {{direction in {list(DIRECTIONS)}, "
                                    f"speed in {list(SPEEDS)}}}, got {act!r}", record=rec["id"])
        im = imaging.open_rgb(images_dir / rec["image"])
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
