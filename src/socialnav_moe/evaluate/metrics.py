"""Text-similarity metrics of the paper's evaluation (Section IV-A): BERTScore P/R/F1, SBERT
cosine and Sentence Mover's Similarity, each between a predicted and a reference action answer.

Models are loaded once per process (``functools.lru_cache``) and reused for every batch.
"""

from __future__ import annotations

import functools
import re

import numpy as np

from socialnav_moe.scoring.bertscore import get_scorer, resolve_model, score_pairs

_SENTENCE = re.compile(r"[^.!?]+[.!?]*")
_WORD = re.compile(r"[a-z0-9]+(?:'[a-z]+)?")


# ----------------------------------------------------------------------------- BERTScore
def rescale(value: float, baseline: float) -> float:
    """BERTScore's baseline rescaling (Zhang et al. 2020, Sec. 5): (x - b) / (1 - b)."""
    return (value - baseline) / (1.0 - baseline)


def bertscore(preds: list[str], refs: list[str], model: str, num_layers: int,
              baseline: dict[str, float] | None = None) -> dict[str, list[float]]:
    """Per-pair BERTScore P, R, F1 (eqs. 8-9), rescaled when ``baseline`` has p, r, f."""
    s = get_scorer(model, num_layers).score(preds, refs)
    out = {"p": s.precision, "r": s.recall, "f": s.f1}
    if baseline:
        out = {k: [rescale(v, baseline[k]) for v in vals] for k, vals in out.items()}
    return out


def unrelated_pairs(texts: list[str], n: int, seed: int = 0) -> tuple[list[str], list[str]]:
    """``n`` pairs of different texts drawn with a fixed seed: the baseline's population."""
    rng = np.random.default_rng(seed)
    i = rng.integers(0, len(texts), size=n)
    j = (i + rng.integers(1, len(texts), size=n)) % len(texts)
    return [texts[k] for k in i], [texts[k] for k in j]


def bertscore_baseline(texts: list[str], model: str, num_layers: int, n: int = 2000,
                       seed: int = 0) -> dict[str, float]:
    """Mean raw P, R, F1 over unrelated pairs of ``texts`` (bert_score ships such baselines,
    computed on Common Crawl, for its hub models; a local model needs its own). Each distinct
    text is embedded once (the pool is small, the pairs many), shortest first (little padding),
    texts of one length in alphabetical order: the batches, and so the float rounding of each
    embedding, must not follow the iteration order of a ``set`` (Python's per-process string
    hash), which made the baseline differ in its tenth digit between two identical runs."""
    a, b = unrelated_pairs(texts, n, seed)
    pool = sorted(set(texts), key=lambda t: (len(t), t))
    table = dict(zip(pool, get_scorer(model, num_layers).embed(pool)))
    s = score_pairs(lambda xs: [table[x] for x in xs], a, b)
    return {"p": float(np.mean(s.precision)), "r": float(np.mean(s.recall)), "f": float(np.mean(s.f1))}


# ----------------------------------------------------------------------------- SBERT-cos
@functools.lru_cache(maxsize=2)
def sentence_model(name: str = "minilm"):
    from sentence_transformers import SentenceTransformer

    from socialnav_moe.proc import accelerator

    return SentenceTransformer(resolve_model(name), device=accelerator(),
                               model_kwargs={"use_safetensors": True})


def sbert_cos(preds: list[str], refs: list[str], model: str = "minilm") -> list[float]:
    """Cosine similarity of the sentence-transformers embeddings of each pair."""
    enc = sentence_model(model).encode(list(preds) + list(refs), normalize_embeddings=True,
                                       convert_to_numpy=True, batch_size=64)
    a, b = enc[: len(preds)], enc[len(preds):]
    return [float(x) for x in np.sum(a * b, axis=1)]


# ----------------------------------------------------------------------------- SMS
class WordVectors:
    """Static word vectors: the mean input (word-piece) embedding of a word's pieces in the
    sentence model's transformer. SMS needs non-contextual word vectors (Clark et al. used
    GloVe, which cannot be downloaded here); these come with the bundled all-MiniLM-L6-v2."""

    def __init__(self, model: str = "minilm"):
        st = sentence_model(model)
        hf = st[0].auto_model
        self.tokenizer = st.tokenizer
        self.table = hf.get_input_embeddings().weight.detach().cpu().numpy()
        self._cache: dict[str, np.ndarray] = {}

    def __call__(self, word: str) -> np.ndarray:
        if word not in self._cache:
            ids = self.tokenizer(word, add_special_tokens=False)["input_ids"]
            self._cache[word] = self.table[ids].mean(axis=0)
        return self._cache[word]


@functools.lru_cache(maxsize=2)
def word_vectors(model: str = "minilm") -> WordVectors:
    return WordVectors(model)


def sentence_bag(text: str, vectors) -> tuple[np.ndarray, np.ndarray]:
    """A text as a bag of sentences: each the mean of its word vectors, weighted by its word
    count (Clark, Celikyilmaz, Smith 2019, Sec. 3); weights sum to 1."""
    embs, counts = [], []
    for sent in _SENTENCE.findall(text):
        words = _WORD.findall(sent.lower())
        if words:
            embs.append(np.mean([vectors(w) for w in words], axis=0))
            counts.append(len(words))
    if not embs:
        return np.zeros((0, 1)), np.zeros(0)
    w = np.asarray(counts, dtype=np.float64)
    return np.asarray(embs, dtype=np.float64), w / w.sum()


def sentence_movers_similarity(pred: str, ref: str, vectors) -> float:
    """SMS = exp(-EMD) between the sentence bags, Euclidean ground distance (POT's exact EMD).
    An empty text has similarity 0 to anything."""
    import ot

    (xa, wa), (xb, wb) = sentence_bag(pred, vectors), sentence_bag(ref, vectors)
    if not len(wa) or not len(wb):
        return 0.0
    cost = ot.dist(xa, xb, metric="euclidean")
    return float(np.exp(-ot.emd2(wa, wb, cost)))


def sms(preds: list[str], refs: list[str], model: str = "minilm") -> list[float]:
    vectors = word_vectors(model)
    return [sentence_movers_similarity(p, r, vectors) for p, r in zip(preds, refs)]
