"""``python -m socialnav_moe synth``: the synthetic SNEI-like set and the pretraining corpus.

Every scene has its own random stream, ``SeedSequence(seed, spawn_key=(stream, index))``: the
fine-tuning set (train first, then test) is stream 0, the pretraining corpus stream 1 and the
validation scenes stream 2, so none share a seed, and the output does not depend on how the work
is split over processes (nor the validation scenes on ``n_train`` and ``n_test``). A scene equal
to one drawn before it is redrawn (spawn key ``(stream, index, attempt)``).

Outputs, each written whole or not at all:

* ``OUT/{train,test}.jsonl`` (and ``OUT/val.jsonl`` with ``data.n_val`` > 0: the scenes to make
  configuration choices on, so that the test scenes stay for the report) +
  ``OUT/images/<id>.png``: LLaVA-layout records with ``meta``
  (turn kinds, annotated and acceptable actions, norms, the scene). ``data.annotator`` chooses
  the annotated action: ``preferred`` (the planner's choice, one consistent annotator) or
  ``sampled`` (varying among the acceptable actions; :func:`planner.annotate`).
* ``PRE/captions.jsonl`` + ``PRE/images.npy`` (N x H x W x 3 uint8, same order). Each line has
  the scene's ``caption`` (Step I and the towers' pretraining), its annotated and acceptable
  actions (the towers' probe) and its five-turn ``conversations`` (text only: the generated text
  the tiny language models are pretrained on, ``pretrain-lm``).
"""

from __future__ import annotations

import collections
import itertools
import multiprocessing
import os
import sys
from pathlib import Path

import numpy as np
from PIL import Image

from socialnav_moe import io
from socialnav_moe.context import Context
from socialnav_moe.data import conversations, draw, scenes
from socialnav_moe.data.planner import analyse, annotate
from socialnav_moe.data.scene_model import Scene
from socialnav_moe.settings import SyntheticData

FINETUNE, PRETRAIN, VAL = 0, 1, 2      # spawn-key streams
CHUNK = 2500                   # pretraining scenes per worker task
PROGRESS_EVERY = 5000


def scene_rng(seed: int, stream: int, index: int, attempt: int = 0) -> np.random.Generator:
    key = (stream, index) if attempt == 0 else (stream, index, attempt)
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=key))


def scene_key(scene: Scene) -> str:
    """Equal for equal scenes (the dataclass repr names every field)."""
    return repr(scene)


def draw_scene(seed: int, stream: int, index: int,
               taken: set[str] | frozenset[str]) -> tuple[Scene, np.random.Generator]:
    """The scene of one index (and its rng, to go on drawing from), avoiding ``taken`` scenes."""
    for attempt in itertools.count():
        rng = scene_rng(seed, stream, index, attempt)
        scene = scenes.sample_scene(rng)
        if scene_key(scene) not in taken:
            return scene, rng


def _action(a: tuple[str, str]) -> dict:
    return {"direction": a[0], "speed": a[1]}


def finetune_record(scene: Scene, rng: np.random.Generator, rid: str,
                    annotator: str = "sampled") -> dict:
    """One LLaVA-layout record with its meta (the scene state is never shown to the model)."""
    analysis = analyse(scene)
    action = annotate(analysis, rng, annotator)
    turns, kinds = conversations.dialogue(scene, action, analysis.norms, rng)
    return {"id": rid, "image": f"{rid}.png", "conversations": turns,
            "meta": {"turn_kinds": kinds, "action": _action(action),
                     "acceptable": [list(a) for a in analysis.acceptable],
                     "norms": analysis.norms, "scene": scene.to_dict()}}


def split_ids(n_train: int, n_test: int, n_val: int = 0) -> list[tuple[str, int, int]]:
    """``(record id, stream, index)`` of every fine-tuning scene: train, test, then validation."""
    return ([(f"train-{i:04d}", FINETUNE, i) for i in range(n_train)]
            + [(f"test-{i:04d}", FINETUNE, n_train + i) for i in range(n_test)]
            + [(f"val-{i:04d}", VAL, i) for i in range(n_val)])


def write_finetune(data: SyntheticData, out: Path) -> set[str]:
    """Write the train/test (/val) set into ``out``; return the keys of its scenes."""
    taken: set[str] = set()
    records: dict[str, list[dict]] = collections.defaultdict(list)   # split -> records, in order
    (out / "images").mkdir(parents=True)
    for rid, stream, index in split_ids(data.n_train, data.n_test, data.n_val):
        scene, rng = draw_scene(data.seed, stream, index, taken)
        taken.add(scene_key(scene))
        records[rid.split("-")[0]].append(finetune_record(scene, rng, rid, data.annotator))
        img = draw.render(scene, data.image_size)
        Image.fromarray(img).save(out / "images" / f"{rid}.png", format="PNG")
    for split, recs in records.items():
        io.write_jsonl(out / f"{split}.jsonl", recs)
    return taken


def pretrain_chunk(job: tuple) -> list[dict]:
    """Scenes ``start:stop`` of the corpus: fill their rows of the image file, return their lines."""
    seed, start, stop, size, npy, taken, who = job
    images = np.load(npy, mmap_mode="r+")
    width = max(5, len(str(images.shape[0] - 1)))
    captions = []
    for i in range(start, stop):
        scene, rng = draw_scene(seed, PRETRAIN, i, taken)
        analysis = analyse(scene)
        text = conversations.caption(scene, rng)
        action = annotate(analysis, rng, who)
        turns, _ = conversations.dialogue(scene, action, analysis.norms, rng)
        captions.append({"id": f"pre-{i:0{width}d}", "caption": text, "action": _action(action),
                         "acceptable": [list(a) for a in analysis.acceptable],
                         "conversations": turns})
        images[i] = draw.render(scene, size)
    images.flush()
    return captions


def write_pretrain(data: SyntheticData, out: Path, taken: set[str], workers: int) -> None:
    """Write ``captions.jsonl`` and ``images.npy`` of the pretraining corpus into ``out``."""
    n, size = data.pretrain_scenes, data.image_size
    out.mkdir(parents=True, exist_ok=True)
    npy = out / "images.npy"
    np.lib.format.open_memmap(npy, mode="w+", dtype=np.uint8, shape=(n, size, size, 3)).flush()
    jobs = [(data.seed, s, min(s + CHUNK, n), size, str(npy), frozenset(taken), data.annotator)
            for s in range(0, n, CHUNK)]
    captions: list[dict] = []
    with _pool(workers if len(jobs) > 1 else 1) as pool:
        for chunk in pool.imap(pretrain_chunk, jobs):
            done = len(captions) + len(chunk)
            if done // PROGRESS_EVERY > len(captions) // PROGRESS_EVERY or done == n:
                print(f"synth: pretraining corpus {done}/{n} scenes", file=sys.stderr, flush=True)
            captions += chunk
    io.write_jsonl(out / "captions.jsonl", captions)


class _Serial:
    """A stand-in for a process pool of one."""

    imap = staticmethod(map)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _pool(workers: int):
    return multiprocessing.Pool(workers) if workers > 1 else _Serial()


def generate(data: SyntheticData, out: Path, pretrain_out: Path | None = None,
             workers: int | None = None) -> None:
    """Write a profile's synthetic set into ``out`` and its corpus into ``pretrain_out``."""
    workers = workers or min(2, os.cpu_count() or 1)
    with io.atomic_path(out, is_dir=True) as tmp:
        taken = write_finetune(data, Path(tmp))
        if pretrain_out is not None:
            with io.atomic_path(pretrain_out, is_dir=True) as pre:
                write_pretrain(data, Path(pre), taken, workers)


def main(args, ctx: Context) -> int:
    from socialnav_moe import config

    data = ctx.settings.data
    if not ctx.settings.synthetic:
        raise config.ConfigError(ctx.config_file, "profile data.source is not 'synthetic'",
                                 record=f"profiles.{ctx.profile}.data.source")
    pretrain = Path(args.pretrain_out) if args.pretrain_out else None
    generate(data, Path(args.out), pretrain)
    val = f" + {data.n_val} validation" if data.n_val else ""
    print(f"synth: {data.n_train} train + {data.n_test} test{val} scenes -> {args.out}"
          + (f"; {data.pretrain_scenes} pretraining scenes -> {pretrain}" if pretrain else ""),
          file=sys.stderr)
    return 0
