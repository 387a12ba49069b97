"""The three rewards of the paper's RFT stage (Section III-C), batched pure functions.

Each takes the generated responses and their ground-truth answers and returns one reward per
response: ``(responses: list[str], references: list[str]) -> list[float]``.
"""

from __future__ import annotations

import re
import string

_PUNCT = re.compile(f"[{re.escape(string.punctuation)}]")


def normalize(text: str) -> str:
    """Case-folded, punctuation removed, whitespace collapsed: the text eq. (6) compares."""
    return " ".join(_PUNCT.sub(" ", text.casefold()).split())


def _check(responses: list[str], references: list[str]) -> None:
    if len(responses) != len(references):
        raise ValueError(f"{len(responses)} responses but {len(references)} references")


def hard_reward(responses: list[str], references: list[str]) -> list[float]:
    """Eq. (6): 1 when the response equals the ground truth (after ``normalize``), else 0."""
    _check(responses, references)
    return [float(normalize(y) == normalize(g)) for y, g in zip(responses, references)]


def character_reward(responses: list[str], references: list[str]) -> list[float]:
    """Eq. (7): |C_y ∩ C_ref| / max(1, |C_ref|) over the sets of characters of the raw texts
    (the recall of the reference's distinct characters; case and spaces count as characters)."""
    _check(responses, references)
    return [len(set(y) & set(g)) / max(1, len(set(g))) for y, g in zip(responses, references)]


def ssr_reward(responses: list[str], references: list[str], *, scorer=None,
               model: str = "minilm", num_layers: int = 6) -> list[float]:
    """Eq. (10): the semantic similarity reward R_SSR = BERTScore-F1(response, ground truth)
    (eqs. 8-9), with ``scorer`` or the process-wide scorer of ``model`` at ``num_layers``."""
    _check(responses, references)
    if scorer is None:
        from socialnav_moe.scoring.bertscore import get_scorer
        scorer = get_scorer(model, num_layers)
    return scorer.score(list(responses), list(references)).f1


REWARDS = {"hard": hard_reward, "char": character_reward, "ssr": ssr_reward}
