"""Training rows of the SFT-style stages (``align``, ``sft``, ``moeft``).

**Rows** in TRL's conversational vision format, ``{"messages": [{"role", "content"}...],
"images": [PIL image]}``, with the literal ``<image>`` removed from the first user turn
(TRL's collator inserts the image placeholder before the first user text itself):
:func:`dialogue_rows` (``turns="multi"``: one sample per dialogue, every assistant answer
supervised; ``turns="single"``: one sample per question/answer pair, no history, the image
with every sample), :func:`caption_rows` (Step I: instruction + caption) and, text only,
:func:`corpus_dialogue_rows` (``pretrain-lm``: the corpus scenes' dialogues); :func:`to_dataset`
turns them into the trainer's dataset and :func:`row_length` gives the length its sampler groups by.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterable

from socialnav_moe.data.records import load_image, strip_image_token
from socialnav_moe.errors import InputError


def dialogue_messages(record: dict, turns: str) -> list[list[dict]]:
    """The chat samples of one record: ``[whole dialogue]`` (multi) or one per pair (single)."""
    from socialnav_moe.data import snei

    pairs = [(strip_image_token(q), a) for q, a in snei.pairs(record)]
    if turns == "multi":
        msgs = []
        for q, a in pairs:
            msgs += [{"role": "user", "content": q}, {"role": "assistant", "content": a}]
        return [msgs]
    if turns == "single":
        return [[{"role": "user", "content": q}, {"role": "assistant", "content": a}] for q, a in pairs]
    raise ValueError(f"turns must be 'multi' or 'single', got {turns!r}")


def dialogue_rows(records: Iterable[dict], images_dir: str | Path, turns: str = "multi") -> list[dict]:
    """TRL rows of validated records (see the module docstring); the image goes with every row."""
    rows = []
    for rec in records:
        image = load_image(images_dir, rec["image"])
        for msgs in dialogue_messages(rec, turns):
            rows.append({"messages": msgs, "images": [image]})
    return rows


def caption_rows(corpus: str | Path, max_samples: int | None = None, source: str = "caption") -> list[dict]:
    """Step I rows: the first ``max_samples`` corpus images, instruction + caption each.

    ``corpus`` is a pretraining corpus folder (``captions.jsonl`` + ``images.npy``, smoke/tiny)
    or a LLaVA-format alignment set (a ``.json``/``.jsonl`` of records whose first human turn
    holds ``<image>`` and whose gpt answer is the caption, images under ``images/``). In a corpus
    folder, ``source`` picks the text: ``"caption"``, the scene's caption after one of the
    alignment instructions; ``"first_turn"``, the first question and answer of the scene's
    dialogue (its description, as a LLaVA-format record's first pair is read).
    """
    import numpy as np
    from PIL import Image

    from socialnav_moe.train.instructions import caption_instruction
    from socialnav_moe.train.tokenizer_stage import corpus_captions

    if source not in ("caption", "first_turn"):
        raise ValueError(f"caption source must be 'caption' or 'first_turn', got {source!r}")
    corpus = Path(corpus)
    if (corpus / "images.npy").is_file():
        if source == "caption":
            pairs = [(caption_instruction(i), c) for i, c in enumerate(corpus_captions(corpus))]
        else:
            pairs = [(strip_image_token(c[0]["value"]), c[1]["value"])
                     for c in corpus_conversations(corpus)]
        images = np.load(corpus / "images.npy", mmap_mode="r")
        if images.ndim != 4 or images.shape[-1] != 3 or images.dtype != np.uint8:
            raise InputError(corpus / "images.npy", f"expected uint8 N x H x W x 3, got "
                             f"{images.dtype} {tuple(images.shape)}")
        if len(images) != len(pairs):
            raise InputError(corpus, f"{len(images)} images but {len(pairs)} captions")
        n = len(pairs) if max_samples is None else min(int(max_samples), len(pairs))
        return [{"messages": [{"role": "user", "content": pairs[i][0]},
                              {"role": "assistant", "content": pairs[i][1]}],
                 "images": [Image.fromarray(np.asarray(images[i]))]} for i in range(n)]
    return _llava_caption_rows(corpus, max_samples)


def llava_corpus_file(corpus: Path) -> Path:
    """The caption file of a LLaVA-format alignment corpus: ``corpus`` itself when it is a
    ``.json``/``.jsonl`` file (the paper profile names ``blip_laion_cc_sbu_558k.json``), else the
    one such file in the folder ``corpus``, a ``*_meta.json`` beside it left out (LLaVA-Pretrain
    ships ``blip_laion_cc_sbu_558k_meta.json``)."""
    if corpus.is_file():
        return corpus
    files = sorted(f for f in [*corpus.glob("*.json"), *corpus.glob("*.jsonl")]
                   if not f.name.endswith("_meta.json"))
    if len(files) != 1:
        raise InputError(corpus, "expected images.npy + captions.jsonl, or exactly one LLaVA-format "
                         f".json/.jsonl file, found {[f.name for f in files]}")
    return files[0]


def _llava_caption_rows(corpus: Path, max_samples: int | None) -> list[dict]:
    """Rows of a LLaVA-format alignment set (e.g. LLaVA-558K's ``blip_laion_cc_sbu_558k.json``,
    images under ``images/`` beside it). The rows hold image *paths*, each checked to exist;
    :func:`to_dataset` opens an image only when its row is read (by a DataLoader worker where the
    stage has ``dataloader_workers``), so 558K images are never all in memory."""
    from socialnav_moe.data.snei import read_records

    file = llava_corpus_file(corpus)
    images_dir = file.parent / "images"
    rows = []
    for i, rec in enumerate(read_records(file)):
        if max_samples is not None and len(rows) >= int(max_samples):
            break
        where = rec.get("id", f"record {i + 1}") if isinstance(rec, dict) else f"record {i + 1}"
        try:
            conv = rec["conversations"]
            question, answer = conv[0]["value"], conv[1]["value"]
            image = images_dir / rec["image"]
        except (KeyError, IndexError, TypeError):
            raise InputError(file, "expected 'image' and a human/gpt 'conversations' pair",
                             record=where) from None
        if not image.is_file():
            raise InputError(file, f"image file not found: {image}", record=where)
        rows.append({"messages": [{"role": "user", "content": strip_image_token(question)},
                                  {"role": "assistant", "content": answer}], "images": [str(image)]})
    if not rows:
        raise InputError(file, "no records")
    return rows


def corpus_conversations(corpus: str | Path, max_samples: int | None = None) -> list[list[dict]]:
    """The ``conversations`` of the first ``max_samples`` corpus scenes (``captions.jsonl``),
    each checked to alternate human/gpt turns with string values."""
    from socialnav_moe.io import read_jsonl

    path = Path(corpus) / "captions.jsonl"
    out = []
    for i, line in enumerate(read_jsonl(path)):
        if max_samples is not None and len(out) >= int(max_samples):
            break
        rid = line.get("id", f"record {i + 1}")
        conv = line.get("conversations")
        if not isinstance(conv, list):
            raise InputError(path, "no 'conversations' (regenerate the corpus with synth)", record=rid)
        speakers = [t.get("from") if isinstance(t, dict) and isinstance(t.get("value"), str) else None
                    for t in conv]
        if not conv or len(conv) % 2 or speakers != ["human", "gpt"] * (len(conv) // 2):
            raise InputError(path, "'conversations' must alternate human/gpt turns with string values",
                             record=rid)
        out.append(conv)
    if not out:
        raise InputError(path, "no dialogues")
    return out


def corpus_dialogue_rows(corpus: str | Path, max_samples: int | None = None) -> list[dict]:
    """``pretrain-lm`` rows: the five-turn dialogues of the first ``max_samples`` corpus scenes
    (``captions.jsonl`` ``conversations``), text only (``<image>`` removed, no image)."""
    return [{"messages": dialogue_messages({"conversations": conv}, "multi")[0]}
            for conv in corpus_conversations(corpus, max_samples)]


def row_length(row: dict) -> int:
    """Characters of a row's messages: the length the trainer's sampler groups batches by
    (every row has one image, so the text decides how much padding a batch carries)."""
    return sum(len(m["content"]) for m in row["messages"])


def _opened(image):
    """A row's image: a PIL image as it is, a path opened now (:func:`socialnav_moe.imaging.open_rgb`)."""
    from socialnav_moe import imaging

    return imaging.open_rgb(image) if isinstance(image, (str, Path)) else image


def to_dataset(rows: list[dict]):
    """A ``datasets.Dataset`` of the rows' messages; in-memory images stay in memory, image paths
    (the LLaVA-558K corpus) are opened when their row is read.

    ``Dataset.from_list`` would PNG-encode every image into Arrow (seconds for thousands of
    small images); instead the dataset holds the messages and a row index, and a format
    transform hands each accessed row its PIL images (so the trainer must keep unused columns,
    see :func:`training_args`).
    """
    from datasets import Dataset

    if not rows:
        raise ValueError("no training rows")
    if "images" not in rows[0]:                   # text only (pretrain-lm)
        return Dataset.from_dict({"messages": [r["messages"] for r in rows]})
    images = [r["images"] for r in rows]
    ds = Dataset.from_dict({"messages": [r["messages"] for r in rows], "row": list(range(len(rows)))})

    def fetch(batch: dict) -> dict:
        return {"messages": batch["messages"],
                "images": [[_opened(im) for im in images[i]] for i in batch["row"]]}

    return ds.with_transform(fetch)
