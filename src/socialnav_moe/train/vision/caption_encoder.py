"""The small caption encoder the tiny towers are pretrained against (training scaffolding).

Lower-case word/punctuation tokens (:func:`tokenize`), a frequency-ordered corpus vocabulary
(:func:`build_vocab`), 0-padded token ids (:func:`encode_captions`) and :class:`CaptionEncoder`.

The caption encoder reads only the scene captions (never the annotated action), as a
published encoder knows nothing of the robot's task.


"""

from __future__ import annotations

import re
from collections import Counter
from typing import Sequence

import numpy as np
import torch
from torch import nn

MAX_CAPTION_TOKENS = 96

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
