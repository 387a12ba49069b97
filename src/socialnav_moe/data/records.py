"""A dataset folder's records and images, and the prompts built from a record that training,
RFT and evaluation share (the dialogue up to its action question).

A dataset folder holds ``<split>.jsonl`` (validated by :mod:`socialnav_moe.data.snei`) and
``images/``.
"""

from __future__ import annotations

import re
from pathlib import Path

from socialnav_moe import imaging
from socialnav_moe.data import snei
from socialnav_moe.data.snei import IMAGE_TOKEN


def strip_image_token(text: str) -> str:
    """The question without the literal ``<image>`` (and the newline after it)."""
    return text.replace(IMAGE_TOKEN + "\n", "").replace(IMAGE_TOKEN, "").strip()


def load_image(images_dir: str | Path, rel: str):
    """An 8-bit RGB PIL image, fully loaded (:func:`socialnav_moe.imaging.open_rgb`)."""
    return imaging.open_rgb(Path(images_dir) / rel)


def held_out_split(data_dir: str | Path) -> str:
    """The split a stage measures itself on: ``val`` where the data set has one (smoke/tiny), so
    that only the final evaluation reads the test scenes; ``test`` for a set with none (real
    SNEI's train/test split)."""
    return "val" if (Path(data_dir) / "val.jsonl").is_file() else "test"


def load_split(data_dir: str | Path, split: str = "train", action_re: re.Pattern | None = None) -> list[dict]:
    """Validated records of ``DATA/<split>.jsonl`` (images under ``DATA/images``); ``action_re``
    finds the action turn of records without turn kinds (the settings' ``action_regex``)."""
    data_dir = Path(data_dir)
    return snei.load_dataset(data_dir / f"{split}.jsonl", data_dir / "images", action_re)


def action_prompt(record: dict, turns: str = "multi") -> list[dict]:
    """Chat messages up to (and including) the action question, without ``<image>``,
    the earlier answers being the ground truth (teacher forcing)."""
    pairs = snei.pairs(record)
    k = snei.action_pair_index(record)
    if turns == "single":
        return [{"role": "user", "content": strip_image_token(pairs[k][0])}]
    msgs = []
    for q, a in pairs[:k]:
        msgs += [{"role": "user", "content": strip_image_token(q)}, {"role": "assistant", "content": a}]
    msgs.append({"role": "user", "content": strip_image_token(pairs[k][0])})
    return msgs
