"""Multi-turn inference of a VLM on a test split, as the paper evaluates (Sec. IV-A).

For every test image the model answers the dialogue's questions in order, greedily, each one
after its *own* earlier answers; the action turn is scored. ``turns="single"`` asks the action
question alone; ``blank_images`` feeds a constant grey image (does the model use the image?).

**Batched, reusing the key/value cache across turns**: the decoder of one turn is
:mod:`socialnav_moe.model.decode`; the answers equal those of re-encoding the whole context
every turn (``use_cache=False``). Pixel values go with the first turn only: in transformers 5
a call that continues a cache treats its first forward as a prefill, and LLaVA would insert the
image features into input ids that no longer hold image tokens (``Image features and image
tokens do not match``).

**Timing.** A record's ``seconds`` is the wall time of its action turn (encoding, decoding)
divided by the rows decoded together: 1 / its mean is the batched throughput. The paper's FPS
is per frame: :func:`frame_latency` answers a few dialogues one at a time after a warm-up and
times their action turns at batch size 1 (``system.frame_latency``).

**Ground-truth history** (``turns="multi"``): each record's action question is also answered
after the *annotated* earlier answers (teacher forcing, :func:`truth_history_answers`), as
``truth_history_prediction``: beside the own-history answer it separates what the model reads
from the image from what it does with a correct description.

**Routing** (MoE): for each generated token, the top-1 expert of the position that produced it,
per MoE layer; ``routing`` maps each turn kind to the share of those tokens
per expert, averaged over the MoE layers; ``routing_layers`` holds the token counts per MoE layer
and expert over the whole dialogue. ``system.moe`` has each MoE layer's expert divergence
(:func:`socialnav_moe.model.moe.expert_divergence`: have the experts moved apart?).
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

from socialnav_moe.model.decode import generate_turn

GREY = 128


# ----------------------------------------------------------------------------- prompts
def load_images(records: list[dict], images_dir: str | Path, blank_images: bool = False) -> list:
    """The records' RGB images (a constant grey image of the same size with ``blank_images``)."""
    import numpy as np
    from PIL import Image

    from socialnav_moe.data.records import load_image

    out = []
    for rec in records:
        img = load_image(images_dir, rec["image"])
        if blank_images:
            img = Image.fromarray(np.full((img.height, img.width, 3), GREY, dtype=np.uint8))
        out.append(img)
    return out


def dialogue_questions(record: dict, turns: str = "multi") -> list[tuple[str, str, str]]:
    """``(kind, question, reference answer)`` of each turn to ask, ``<image>`` removed."""
    from socialnav_moe.data import snei
    from socialnav_moe.data.records import strip_image_token

    if turns not in ("multi", "single"):
        raise ValueError(f"turns must be 'multi' or 'single', got {turns!r}")
    pairs, k = snei.pairs(record), snei.action_pair_index(record)
    kinds = (record.get("meta") or {}).get("turn_kinds") or \
        [snei.ACTION if i == k else snei.OTHER for i in range(len(pairs))]
    kinds = [snei.ACTION if i == k else kind for i, kind in enumerate(kinds)]
    chosen = [k] if turns == "single" else range(len(pairs))
    return [(kinds[i], strip_image_token(pairs[i][0]), pairs[i][1]) for i in chosen]


def hardware() -> dict:
    """Where the timings were taken: platform, processor, torch threads, device."""
    import torch

    dev = "cuda" if torch.cuda.is_available() else "cpu"
    return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "cpu_count": os.cpu_count(), "torch_threads": torch.get_num_threads(), "device": dev,
            "device_name": torch.cuda.get_device_name(0) if dev == "cuda" else platform.machine(),
            "torch": torch.__version__}


# ----------------------------------------------------------------------------- dialogues
def _routing_shares(counts: dict) -> dict[str, list[float]]:
    """``{kind: [layers, experts] counts}`` -> ``{kind: share per expert, mean over layers}``."""
    out = {}
    for kind, c in counts.items():
        tot = c.sum(dim=-1, keepdim=True).clamp(min=1)
        out[kind] = [round(float(x), 6) for x in (c / tot).mean(dim=0)]
    return out


def predict_batch(model, processor, records: list[dict], images: list, *, turns: str = "multi",
                  use_cache: bool = True, max_new_tokens: int = 64,
                  history_max_new_tokens: int = 128, up_to_action: bool = False,
                  turn_fn=None) -> list[dict]:
    """Run the dialogues of one batch of records; one prediction row per record."""
    from socialnav_moe.data.snei import ACTION

    turn_fn = turn_fn or generate_turn
    plan = [dialogue_questions(r, turns) for r in records]
    if up_to_action:
        plan = [p[:[k for k, _, _ in p].index(ACTION) + 1] for p in plan]
    convs: list[list[dict]] = [[] for _ in records]
    said: list[list[dict]] = [[] for _ in records]
    counts: list[dict] = [{} for _ in records]
    seconds = [0.0] * len(records)
    caches: list = [None] * len(records)
    for t in range(max(len(p) for p in plan)):
        rows = [i for i in range(len(records)) if t < len(plan[i])]
        for i in rows:
            convs[i].append({"role": "user", "content": plan[i][t][1]})
        caps = [max_new_tokens if plan[i][t][0] == ACTION else history_max_new_tokens for i in rows]
        cap = caps[0] if len(set(caps)) == 1 else caps
        cached = [caches[i] for i in rows] if use_cache and t else None
        turn = turn_fn(model, processor, [convs[i] for i in rows], [images[i] for i in rows],
                       cached, cap)
        for j, i in enumerate(rows):
            kind, question, reference = plan[i][t]
            convs[i].append({"role": "assistant", "content": turn.answers[j]})
            said[i].append({"kind": kind, "question": question, "answer": turn.answers[j],
                            "reference": reference})
            caches[i] = turn.rows[j] if use_cache else None
            if kind == ACTION:
                seconds[i] = turn.seconds / len(rows)
            if turn.routing is not None:
                counts[i][kind] = counts[i].get(kind, 0) + turn.routing[j]
    out = []
    for rec, turns_, sec, cnt in zip(records, said, seconds, counts):
        act = next(x for x in turns_ if x["kind"] == ACTION)
        row = {"id": rec["id"], "image": rec["image"], "question": act["question"],
               "reference": act["reference"], "prediction": act["answer"], "turns": turns_,
               "seconds": sec}
        if cnt:
            row["routing"] = _routing_shares(cnt)
            row["routing_layers"] = [[int(x) for x in layer] for layer in sum(cnt.values())]
        if rec.get("meta"):
            row["meta"] = rec["meta"]
        out.append(row)
    return out


def predict_records(model, processor, records: list[dict], images_dir: str | Path, *,
                    turns: str = "multi", blank_images: bool = False, use_cache: bool = True,
                    batch_size: int = 60, max_new_tokens: int = 64,
                    history_max_new_tokens: int = 128, up_to_action: bool = False,
                    turn_fn=None) -> list[dict]:
    """Prediction rows of ``records`` (see the module docstring), in the records' order."""
    images = load_images(records, images_dir, blank_images)
    rows: list[dict] = []
    for i in range(0, len(records), batch_size):
        rows += predict_batch(model, processor, records[i:i + batch_size], images[i:i + batch_size],
                              turns=turns, use_cache=use_cache, max_new_tokens=max_new_tokens,
                              history_max_new_tokens=history_max_new_tokens,
                              up_to_action=up_to_action, turn_fn=turn_fn)
    return rows


def truth_history_answers(model, processor, records: list[dict], images_dir: str | Path, *,
                          turns: str = "multi", blank_images: bool = False, max_new_tokens: int = 64,
                          batch_size: int = 60) -> list[str]:
    """The greedy action answer of each record after its ground-truth earlier answers
    (``turns="single"``: the action question alone)."""
    from socialnav_moe.data.records import action_prompt
    from socialnav_moe.model.decode import generate_batch

    images = load_images(records, images_dir, blank_images)
    convs = [action_prompt(rec, turns) for rec in records]
    return generate_batch(model, processor, convs, images, max_new_tokens, batch_size)


def frame_latency(model, processor, records: list[dict], images_dir: str | Path, *, frames: int = 8,
                  warmup: int = 2, turns: str = "multi", blank_images: bool = False,
                  use_cache: bool = True, max_new_tokens: int = 64,
                  history_max_new_tokens: int = 128, turn_fn=None) -> dict | None:
    """Seconds of the action turn at batch size 1, as a robot would ask for one frame.

    The first ``warmup`` records are answered and discarded (lazy initialisation, allocator,
    caches), then ``frames`` records are answered one at a time, up to their action turn; the
    result is the mean seconds of those action turns and ``fps = 1 / mean``. None when
    ``frames`` is 0.
    """
    if frames <= 0 or not records:
        return None
    picked = [records[i % len(records)] for i in range(warmup + frames)]
    images = load_images(picked, images_dir, blank_images)
    seconds = []
    for i, (rec, img) in enumerate(zip(picked, images)):
        row = predict_batch(model, processor, [rec], [img], turns=turns, use_cache=use_cache,
                            max_new_tokens=max_new_tokens, up_to_action=True,
                            history_max_new_tokens=history_max_new_tokens, turn_fn=turn_fn)[0]
        if i >= warmup:
            seconds.append(row["seconds"])
    mean = sum(seconds) / len(seconds)
    return {"frames": frames, "warmup": warmup, "batch_size": 1, "seconds_mean": mean,
            "fps": 1.0 / mean if mean > 0 else None}


def run(model_dir: str | Path, data_dir: str | Path, *, split: str = "test", turns: str = "multi",
        blank_images: bool = False, use_cache: bool = True, batch_size: int = 60,
        max_new_tokens: int = 64, history_max_new_tokens: int = 128, action_re=None,
        fps_frames: int = 8) -> list[dict]:
    """Load the model and the split, predict every record; each row carries ``system``: the
    model, its parameter counts (total, active), the settings, the hardware and the per-frame
    latency of ``fps_frames`` action turns at batch size 1 (:func:`frame_latency`)."""
    import torch

    from socialnav_moe.data.records import load_split
    from socialnav_moe.model.moe import expert_divergences, param_counts
    from socialnav_moe.model.weights import load

    records = load_split(data_dir, split, action_re)
    model, processor = load(model_dir)
    if torch.cuda.is_available():
        model.to("cuda")
    rows = predict_records(model, processor, records, Path(data_dir) / "images", turns=turns,
                           blank_images=blank_images, use_cache=use_cache, batch_size=batch_size,
                           max_new_tokens=max_new_tokens,
                           history_max_new_tokens=history_max_new_tokens)
    if turns == "multi":
        truth = truth_history_answers(model, processor, records, Path(data_dir) / "images",
                                      blank_images=blank_images, max_new_tokens=max_new_tokens,
                                      batch_size=batch_size)
        rows = [{**r, "truth_history_prediction": a} for r, a in zip(rows, truth)]
    latency = frame_latency(model, processor, records, Path(data_dir) / "images", frames=fps_frames,
                            turns=turns, blank_images=blank_images, use_cache=use_cache,
                            max_new_tokens=max_new_tokens, history_max_new_tokens=history_max_new_tokens)
    counts = param_counts(model)
    info = {"model": str(model_dir), "params_total": counts["total"], "params_active": counts["active"],
            "turns": turns, "cache": bool(use_cache), "batch_size": int(batch_size),
            "blank_images": bool(blank_images), "hardware": hardware(), "frame_latency": latency,
            "moe": {"expert_divergence": expert_divergences(model)}}
    return [{**r, "system": info} for r in rows]


def predict_args(args) -> dict:
    """The keyword arguments of :func:`run` from the parsed CLI arguments."""
    return dict(split=args.split, turns=args.turns, blank_images=args.blank_images,
                use_cache=not args.no_cache, batch_size=args.batch_size,
                max_new_tokens=args.max_new_tokens,
                history_max_new_tokens=args.history_max_new_tokens, fps_frames=args.fps_frames)


def main(args, ctx) -> int:
    """``predict``: a split's predictions.jsonl."""
    import sys

    from socialnav_moe.io import write_jsonl
    from socialnav_moe.proc import quiet, set_threads

    set_threads()
    quiet()
    rows = run(args.model, args.data, action_re=ctx.action_regex,
               **predict_args(args))
    write_jsonl(args.out, rows)
    batched = len(rows) / max(sum(r["seconds"] for r in rows), 1e-9)
    frame = (rows[0]["system"]["frame_latency"] or {}).get("fps") if rows else None
    print(f"predict: {len(rows)} records, action turns {batched:.1f}/s batched, per frame "
          f"{'n/a' if frame is None else f'{frame:.1f}'} FPS -> {args.out}", file=sys.stderr)
    return 0
