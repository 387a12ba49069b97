"""``python -m socialnav_moe tokenizer``: the smoke/tiny profiles' byte-level BPE tokenizer.

Trained (deterministically, :func:`socialnav_moe.model.tokenizer.train_tokenizer`) on every turn of the
fine-tuning *training* dialogues (the test split is never read), the pretraining captions and
the alignment instructions, with ``profiles.<p>.model.text.vocab_size`` tokens. Saved with
``save_pretrained`` to ``OUT`` (written whole or not at all). The paper profile has no such
stage: each published language model keeps its own tokenizer.
"""

from __future__ import annotations

import sys
from pathlib import Path

from socialnav_moe import config, io
from socialnav_moe.errors import InputError


def corpus_captions(corpus: str | Path) -> list[str]:
    """The captions of a pretraining corpus folder (``captions.jsonl``), in file order."""
    path = Path(corpus) / "captions.jsonl"
    out = []
    for n, rec in io.read_jsonl_lines(path, missing="pretraining captions not found", objects=False):
        cap = rec.get("caption") if isinstance(rec, dict) else None
        if not isinstance(cap, str) or not cap.strip():
            raise InputError(path, "record has no non-empty 'caption' string", record=f"line {n}")
        out.append(cap)
    if not out:
        raise InputError(path, "no captions")
    return out


def training_texts(data_dir: str | Path, corpus: str | Path | None) -> list[str]:
    """Texts the tokenizer learns from: train dialogues, captions, alignment instructions."""
    from socialnav_moe.data import snei
    from socialnav_moe.train.instructions import CAPTION_INSTRUCTIONS

    data_dir = Path(data_dir)
    records = snei.load_dataset(data_dir / "train.jsonl", data_dir / "images")
    texts = [t["value"].replace(snei.IMAGE_TOKEN, "").strip() for r in records
             for t in r["conversations"]]
    if corpus is not None:
        texts += corpus_captions(corpus)
    texts += list(CAPTION_INSTRUCTIONS)
    return texts


def main(args, ctx) -> int:
    from socialnav_moe import tracking
    from socialnav_moe.io import atomic_path
    from socialnav_moe.model.tokenizer import train_tokenizer

    profile, text = ctx.profile, ctx.settings.model.text
    if text is None:
        raise config.ConfigError(ctx.config_file, "this profile uses each checkpoint's own tokenizer "
                                 "(no model.text settings)", record=f"profiles.{profile}.model")
    texts = training_texts(args.data, args.corpus)
    params = {"vocab_size": text.vocab_size, "texts": len(texts),
              "inputs": {"data": args.data, "corpus": args.corpus}}
    with tracking.run("tokenizer", profile, params=params) as ml:
        tok = train_tokenizer(texts, text.vocab_size)
        with atomic_path(args.out, is_dir=True) as tmp:
            tok.save_pretrained(str(tmp))
        ml.log_metric("tokens", len(tok))
    print(f"tokenizer: {len(tok)} tokens from {len(texts)} texts -> {args.out}", file=sys.stderr)
    return 0
