"""Quick action accuracy: a diagnostic beside the evaluation stage (``evaluate``).

For every record of a split, the prompt is the image and the dialogue up to the action question,
with the *ground-truth* earlier answers (multi-turn; ``turns="single"``: the action question
alone, as a single-turn model was trained), then the greedy answer is generated, parsed by
:func:`socialnav_moe.evaluate.actions.parse_action` and compared with ``meta.action``:
exact (direction and speed), direction and speed accuracy. ``blank_images=True`` feeds a
constant grey image instead of the scene (does the model use the image?).
:func:`constant_answer_accuracy` scores the majority action of the training set on the test set.
Generation is batched with left padding (:func:`socialnav_moe.model.decode.generate_batch`;
the full evaluation stage is ``predict`` / ``score`` / ``evaluate``). ``history="generated"``
replaces the ground-truth earlier answers by the model's own (true multi-turn inference): with ground-truth history the earlier
answers already describe the scene in words, so a model can answer the action question from the
text alone, and the blank-image check then measures little; with generated history the
description itself must come from the image.
"""

from __future__ import annotations

import json
from pathlib import Path

from socialnav_moe.evaluate.actions import majority_action, parse_action, score
from socialnav_moe.evaluate.predict import predict_records, truth_history_answers


def _truth(record: dict) -> tuple[str, str]:
    a = record["meta"]["action"]
    return a["direction"], a["speed"]


def generate_answers(model, processor, records: list[dict], images_dir: str | Path, *,
                     turns: str = "multi", blank_images: bool = False, max_new_tokens: int = 40,
                     batch_size: int = 16, history: str = "truth",
                     history_max_new_tokens: int = 96) -> list[str]:
    """Greedy action answers for ``records``.

    ``history="truth"``: the earlier answers are the ground truth (teacher forcing);
    ``"generated"``: the model answers every earlier question itself, turn by turn (true
    multi-turn inference, as the paper evaluates, with :mod:`socialnav_moe.evaluate.predict`),
    and the action question follows its own answers. Ignored with ``turns="single"``.
    """
    if turns == "single" or history == "truth":
        return truth_history_answers(model, processor, records, images_dir, turns=turns,
                                     blank_images=blank_images, max_new_tokens=max_new_tokens,
                                     batch_size=batch_size)
    if history != "generated":
        raise ValueError(f"history must be 'truth' or 'generated', got {history!r}")
    rows = predict_records(model, processor, records, images_dir, turns=turns,
                           blank_images=blank_images, batch_size=batch_size,
                           max_new_tokens=max_new_tokens,
                           history_max_new_tokens=history_max_new_tokens, up_to_action=True)
    return [r["prediction"] for r in rows]


def action_accuracy(model_dir: str | Path, data_dir: str | Path, split: str = "test",
                    blank_images: bool = False, max_new_tokens: int = 40, turns: str = "multi",
                    batch_size: int = 16, return_answers: bool = False,
                    history: str = "truth", history_max_new_tokens: int = 96, cfg: dict | None = None) -> dict:
    """``{"n", "exact", "direction", "speed"}`` of the model's greedy action answers on a split."""
    from socialnav_moe.data.records import load_split
    from socialnav_moe.model.weights import load

    model, processor = load(model_dir)
    records = load_split(data_dir, split, cfg)
    answers = generate_answers(model, processor, records, Path(data_dir) / "images", turns=turns,
                               blank_images=blank_images, max_new_tokens=max_new_tokens,
                               batch_size=batch_size, history=history,
                               history_max_new_tokens=history_max_new_tokens)
    result = score([parse_action(a) for a in answers], [_truth(r) for r in records])
    result.update(split=split, blank_images=bool(blank_images), turns=turns,
                  history=history if turns == "multi" else "none")
    if return_answers:
        result["answers"] = answers
    return result


def constant_answer_accuracy(train: list[dict], test: list[dict]) -> dict:
    """Scores of always answering the training set's majority action on ``test``."""
    action = majority_action(_truth(r) for r in train)
    result = score([action] * len(test), [_truth(r) for r in test])
    result["action"] = list(action)
    return result


def main(args, ctx) -> int:
    from socialnav_moe.data.records import load_split
    from socialnav_moe.proc import set_threads

    set_threads()
    result = action_accuracy(args.model, args.data, args.split, blank_images=args.blank_images,
                             turns=args.turns, return_answers=True, history=args.history, cfg=ctx.cfg)
    result["constant"] = constant_answer_accuracy(load_split(args.data, "train", ctx.cfg),
                                                  load_split(args.data, args.split, ctx.cfg))
    text = json.dumps({k: v for k, v in result.items() if k != "answers"}, indent=2, sort_keys=True)
    if args.out:
        from socialnav_moe.io import write_json

        write_json(args.out, result)
    print(text)
    return 0
