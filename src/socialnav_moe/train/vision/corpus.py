"""The pretraining corpus of the smoke/tiny profiles: ``images.npy`` (uint8 N x H x W x 3) and
``captions.jsonl`` (a ``caption`` and, from the generator, the scene's ``action`` per line)."""

from __future__ import annotations

from pathlib import Path
from typing import NamedTuple

import numpy as np

from socialnav_moe import io
from socialnav_moe.data.scene_model import DIRECTIONS, SPEEDS
from socialnav_moe.errors import InputError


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
    for i, rec in io.read_jsonl_lines(jsonl, missing="captions not found", objects=False):
        try:
            cap = rec["caption"]
        except (KeyError, TypeError):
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
