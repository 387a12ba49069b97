"""A trained model a robot can call, one camera frame at a time.

    from socialnav_moe.evaluate.navigator import Navigator
    nav = Navigator.from_pretrained("results/tiny/.../moe-e4k1/model")
    decision = nav.act("frame.png")                 # or a PIL image, or an H x W x 3 uint8 array
    decision.direction, decision.speed, decision.answer, decision.seconds

    python -m socialnav_moe act --model DIR --image IMG [--question Q] [--history FILE] [--json]

``act`` follows the protocol the paper evaluates (Sec. IV-A; :mod:`socialnav_moe.evaluate.predict`):
without ``history`` the model first answers the perception, prediction and reasoning questions
of the SNEI dialogue, each after its own earlier answers, then the action question; with
``history`` (earlier ``{"question", "answer"}`` turns, e.g. a robot's own log) it answers the
action question after those. Decoding is greedy and reuses the key/value cache across turns
(:func:`socialnav_moe.model.decode.generate_turn`). The answer is parsed into one of the six
directions and three speeds (:func:`socialnav_moe.evaluate.actions.parse_action`; None where it
names none). ``seconds`` is the wall time of the action turn alone, ``dialogue_seconds`` that of
every turn ``act`` ran. The image is read as every stage reads it (:mod:`socialnav_moe.imaging`).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path

from socialnav_moe.data.conversations import QUESTIONS
from socialnav_moe.errors import InputError

EARLIER_QUESTIONS = tuple(QUESTIONS[k][0] for k in ("perception", "prediction", "reasoning"))
ACTION_QUESTION = QUESTIONS["action"][0]


@dataclass
class Decision:
    answer: str
    direction: str | None
    speed: str | None
    seconds: float
    dialogue_seconds: float
    turns: list[dict] = field(default_factory=list)   # every {"question", "answer"}, in order


def as_rgb(image):
    """A path, a PIL image or an H x W x 3 uint8 array, as 8-bit RGB (as every stage reads it)."""
    import numpy as np
    from PIL import Image

    from socialnav_moe import imaging

    if isinstance(image, (str, Path)):
        try:                     # one decode per frame; the validator's check names a failure
            return imaging.open_rgb(image)
        except InputError:
            raise
        except Exception as exc:  # noqa: BLE001 - Pillow raises many types for bad files
            raise InputError(image, imaging.image_problem(image) or str(exc)) from None
    if isinstance(image, np.ndarray):
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise ValueError(f"an image array must be H x W x 3 uint8, got {image.dtype} {image.shape}")
        return Image.fromarray(image)
    return imaging.to_rgb(image)


def check_history(turns, where: str | Path) -> list[dict]:
    """``turns`` if it is a list of ``{"question": str, "answer": str}``, else an
    :class:`InputError` naming ``where`` and the turn."""
    if not isinstance(turns, list):
        raise InputError(where, "a history must be a JSON array of {question, answer} turns")
    for i, t in enumerate(turns, start=1):
        if not (isinstance(t, dict) and isinstance(t.get("question"), str)
                and isinstance(t.get("answer"), str)):
            raise InputError(where, "expected {\"question\": str, \"answer\": str}", record=f"turn {i}")
    return turns


def read_history(path: str | Path) -> list[dict]:
    """A history file: a JSON array of ``{"question": str, "answer": str}``."""
    from socialnav_moe.io import read_json

    return check_history(read_json(path), path)


class Navigator:
    """A trained VLM and its processor, asked for one action per frame."""

    def __init__(self, model, processor, max_new_tokens: int = 64, history_max_new_tokens: int = 128):
        self.model, self.processor = model, processor
        self.max_new_tokens, self.history_max_new_tokens = max_new_tokens, history_max_new_tokens

    @classmethod
    def from_pretrained(cls, path: str | Path, **kw) -> "Navigator":
        """Load a model folder of any stage (safetensors, strict key check, MoE layers rebuilt)."""
        from socialnav_moe.model.weights import load

        model, processor = load(path)
        return cls(model, processor, **kw)

    def act(self, image, history: list[dict] | None = None, question: str = ACTION_QUESTION,
            earlier_questions: tuple[str, ...] = EARLIER_QUESTIONS) -> Decision:
        """The action for ``image`` (module docstring: the protocol, the history, the timing)."""
        from socialnav_moe.evaluate.actions import parse_action
        from socialnav_moe.model.decode import generate_turn

        img = as_rgb(image)
        conv, turns, cache, total = [], [], None, 0.0
        for t in history or []:
            conv += [{"role": "user", "content": t["question"]},
                     {"role": "assistant", "content": t["answer"]}]
            turns.append({"question": t["question"], "answer": t["answer"]})
        asks = [*([] if history is not None else earlier_questions), question]
        for i, q in enumerate(asks):
            conv.append({"role": "user", "content": q})
            cap = self.max_new_tokens if i == len(asks) - 1 else self.history_max_new_tokens
            turn = generate_turn(self.model, self.processor, [conv], [img],
                                 None if cache is None else [cache], cap)
            cache, total = turn.rows[0], total + turn.seconds
            conv.append({"role": "assistant", "content": turn.answers[0]})
            turns.append({"question": q, "answer": turn.answers[0]})
        direction, speed = parse_action(turns[-1]["answer"])
        return Decision(turns[-1]["answer"], direction, speed, turn.seconds, total, turns)


def main(args, ctx) -> int:
    """``act --model DIR --image IMG [--question Q] [--history FILE] [--json]``."""
    from socialnav_moe.model.weights import CheckpointError

    try:
        nav = Navigator.from_pretrained(args.model)
    except CheckpointError as exc:
        raise InputError(args.model, str(exc).removeprefix(f"{args.model}: ")) from None
    history = read_history(args.history) if args.history else None
    d = nav.act(args.image, history=history, question=args.question or ACTION_QUESTION)
    if args.json:
        print(json.dumps(asdict(d), indent=2))
        return 0
    print(f"answer: {d.answer}")
    print(f"direction: {d.direction or '(none named)'}")
    print(f"speed: {d.speed or '(none named)'}")
    print(f"latency: {d.seconds:.3f} s (action turn), {d.dialogue_seconds:.3f} s ({len(d.turns)} "
          f"turns{', the history given' if history is not None else ''})")
    return 0
