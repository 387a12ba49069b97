"""The RFT rewards as TRL reward functions, and the cached SSR (BERTScore) scorer.

:class:`RewardAdapter` wraps one of :data:`socialnav_moe.train.rft.rewards.REWARDS` (hard, char,
SSR) as ``(prompts, completions, reference, **kw) -> list[float]`` and times it;
:class:`CachedScorer` embeds each distinct text once.
"""

from __future__ import annotations

from socialnav_moe.proc import Stopwatch


def completion_text(completion) -> str:
    """The text of one TRL completion: a string, or a conversational list of messages."""
    if isinstance(completion, str):
        return completion
    parts = []
    for message in completion:
        content = message.get("content", "") if isinstance(message, dict) else message
        if isinstance(content, list):
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        parts.append(str(content))
    return "".join(parts)


class CachedScorer:
    """A BERTScore scorer that embeds each distinct text once and keeps its token embeddings
    (LRU, ``max_texts``): a GRPO group repeats its reference G times, and the same answers
    recur across steps. Same numbers as the wrapped scorer (each text is encoded on its own
    attention mask, so its embedding does not depend on the batch it is in), up to float noise."""

    def __init__(self, scorer, max_texts: int = 8192):
        from collections import OrderedDict

        self.scorer, self.max_texts = scorer, int(max_texts)
        self.cache: "OrderedDict[str, tuple]" = OrderedDict()

    def embed(self, texts: list[str]) -> list[tuple]:
        missing = [t for t in dict.fromkeys(texts) if t not in self.cache]
        if missing:
            for t, e in zip(missing, self.scorer.embed(missing)):
                self.cache[t] = e
        out = []
        for t in texts:
            self.cache.move_to_end(t)
            out.append(self.cache[t])
        while len(self.cache) > self.max_texts:
            self.cache.popitem(last=False)
        return out

    def score(self, candidates: list[str], references: list[str]):
        from socialnav_moe.scoring.bertscore import score_pairs

        return score_pairs(self.embed, candidates, references)


def cached_scorer(model: str = "minilm", num_layers: int = 6) -> CachedScorer:
    """The process-wide scorer of ``(model, num_layers)`` behind a :class:`CachedScorer`."""
    from socialnav_moe.scoring.bertscore import get_scorer

    return CachedScorer(get_scorer(str(model), int(num_layers)))


class RewardAdapter:
    """TRL reward function ``(prompts, completions, reference, **kw) -> list[float]`` of one of
    :data:`socialnav_moe.train.rft.rewards.REWARDS`; keeps the time spent and the number of calls."""

    def __init__(self, name: str, *, scorer=None, ssr_model: str = "minilm", ssr_layers: int = 6):
        from socialnav_moe.train.rft.rewards import REWARDS

        if name not in REWARDS:
            raise ValueError(f"unknown reward {name!r}; expected one of {sorted(REWARDS)}")
        self.name, self.fn = name, REWARDS[name]
        if name == "ssr" and scorer is None:
            scorer = cached_scorer(ssr_model, ssr_layers)
        self.kwargs = {"scorer": scorer} if name == "ssr" else {}
        self.__name__ = f"{name}_reward"  # TRL names the logged metric rewards/<__name__>/mean
        self.clock = Stopwatch()

    @property
    def seconds(self) -> float:
        return self.clock.wall

    def score(self, responses: list[str], references: list[str]) -> list[float]:
        with self.clock:
            return [float(r) for r in self.fn(list(responses), list(references), **self.kwargs)]

    def __call__(self, prompts=None, completions=None, reference=None, **kwargs) -> list[float]:
        if reference is None:
            raise ValueError("the RFT dataset needs a 'reference' column (the annotated action answer)")
        return self.score([completion_text(c) for c in completions], list(reference))
