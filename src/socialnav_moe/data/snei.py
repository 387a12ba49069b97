"""Read, validate and write LLaVA-format conversation files; import the real SNEI.

Every stage that reads conversation data calls :func:`load_dataset` (read + validate), so bad
data stops at the first stage that sees it with one ``error: FILE:RECORD: PROBLEM`` line.

Accepted input: a JSON array (first non-space character ``[``) or JSON Lines, of records

    {"id": str, "image": str, "conversations": [{"from": "human"|"gpt", "value": str}, ...],
     "meta": {...}}        # meta optional

``image`` is relative to the image folder. The conversation alternates human/gpt, starts with
a human turn holding ``<image>`` (the only ``<image>`` of the dialogue) and ends with a gpt answer;
at most ``MAX_TURNS`` turns of at most ``MAX_TURN_CHARS`` characters each. Images are checked by
:func:`socialnav_moe.imaging.image_problem` (decodable, not tiny, not a decompression bomb).
``meta.turn_kinds`` has one entry per human/gpt pair and exactly one ``"action"``: the turn that
evaluation scores (next-step action prediction). Raw LLaVA / SNEI records have no meta: the
action turn is then the first pair whose human question matches the action-question pattern
(``config.action_question``) and the other pairs are ``"other"``.

Only the speakers ``"human"`` and ``"gpt"`` are accepted (the LLaVA convention, which SNEI /
Social-LLaVA follows); ``"user"``/``"assistant"`` or ``"system"`` turns are rejected. An integer
``id`` is accepted and turned into a string. Normalised records keep only ``id``, ``image``,
``conversations`` (``from``/``value`` of each turn) and ``meta``; other top-level keys are dropped.

The ``import-snei`` stage (``import_main``, ``split_records``) lives in
:mod:`socialnav_moe.data.snei_import`.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path, PurePosixPath
from typing import Iterable

from socialnav_moe import config, imaging, io
from socialnav_moe.errors import InputError

IMAGE_TOKEN = "<image>"
# Limits far above any real dialogue (SNEI has 5 pairs of a few hundred characters): a record
# past them is a broken export, and refusing it keeps a tokenizer or a collator from choking.
MAX_TURNS = 200
MAX_TURN_CHARS = 100_000
SPEAKERS = ("human", "gpt")
ACTION, OTHER = "action", "other"


# ----------------------------------------------------------------------------- reading
def read_records(path: str | Path) -> list:
    """Parse a JSON array file or a JSON Lines file (blank lines skipped) into a list.

    The elements are returned as parsed; :func:`validate_records` checks them.
    """
    text = io.read_text(path, expected="a JSON or JSON Lines file")
    stripped = text.lstrip()
    if not stripped:
        return []
    if stripped[0] == "[":
        obj = io.parse_json(text, path)
        if not isinstance(obj, list):  # pragma: no cover - '[' always parses to a list
            raise InputError(path, "top level must be a JSON array of records")
        return obj
    return [obj for _, obj in io.parse_jsonl(text, path)]


_type = io.json_type


# ----------------------------------------------------------------------------- images
class _ImageChecker:
    """Checks image paths (inside the folder, present, decodable); caches per path."""

    def __init__(self, images_dir: Path):
        self.root = Path(images_dir)
        self.real_root = self.root.resolve()
        self.seen: dict[str, str | None] = {}

    def problem(self, image: str) -> str | None:
        if image not in self.seen:
            self.seen[image] = self._check(image)
        return self.seen[image]

    def _check(self, image: str) -> str | None:
        rel = PurePosixPath(image)
        if rel.is_absolute() or re.match(r"^[A-Za-z]:[\\/]", image) or image.startswith("\\"):
            return f"image path {image!r} is absolute, expected a path relative to the image folder"
        if ".." in rel.parts or ".." in PurePosixPath(image.replace("\\", "/")).parts:
            return f"image path {image!r} escapes the image folder ('..')"
        path = self.root / rel
        try:
            real = path.resolve()
        except (OSError, RuntimeError) as exc:  # symlink loop
            return f"cannot resolve image path {image!r}: {exc}"
        if not real.is_relative_to(self.real_root):
            return f"image path {image!r} resolves outside the image folder (symlink)"
        if not path.exists():
            return f"image file not found: {path}"
        if not path.is_file():
            return f"image path {image!r} is not a file"
        return imaging.image_problem(path)


# ----------------------------------------------------------------------------- validation
def find_action_pair(conversations: list[dict], action_re: re.Pattern) -> int | None:
    """Index of the first human/gpt pair whose question matches ``action_re``; None if none."""
    for i in range(0, len(conversations) - 1, 2):
        if action_re.search(conversations[i]["value"]):
            return i // 2
    return None


def validate_records(records: list, file: str | Path, images_dir: str | Path,
                     action_re: re.Pattern | None = None) -> list[dict]:
    """Check every record and return them normalised to the project format.

    Raises :class:`InputError` (file, problem, record=<id, or ``record N`` (1-based) where the
    record has no usable id>) on the first problem found. ``action_re`` finds the action turn of
    records without ``meta.turn_kinds`` (default: the built-in action-question phrases).
    """
    file = str(file)
    if action_re is None:
        action_re = config.action_question_regex()
    images_dir = Path(images_dir)
    if not images_dir.is_dir():
        raise InputError(images_dir, "image folder not found" if not images_dir.exists()
                         else "is not a folder, expected the image folder")
    if not isinstance(records, list):
        raise InputError(file, f"top level must be a list of records, got {_type(records)}")
    if not records:
        raise InputError(file, "no records")
    checker = _ImageChecker(images_dir)
    seen: dict[str, int] = {}
    out = []
    for i, rec in enumerate(records):
        out.append(_validate_one(rec, i, file, checker, action_re, seen))
    return out


def _validate_one(rec: object, i: int, file: str, checker: _ImageChecker,
                  action_re: re.Pattern, seen: dict[str, int]) -> dict:
    label: object = f"record {i + 1}"

    def fail(problem: str):
        raise InputError(file, problem, record=label)

    if not isinstance(rec, dict):
        fail(f"record must be an object, got {_type(rec)}")
    # id
    if "id" not in rec:
        fail("missing field 'id'")
    rid = rec["id"]
    if isinstance(rid, bool) or not isinstance(rid, (str, int)):
        fail(f"field 'id' must be a string, got {_type(rid)}")
    rid = str(rid)
    if not rid.strip():
        fail("field 'id' is empty")
    if rid in seen:
        label = rid
        fail(f"duplicate id (also record {seen[rid] + 1})")
    seen[rid] = i
    label = rid
    # image
    if "image" not in rec:
        fail("missing field 'image'")
    image = rec["image"]
    if not isinstance(image, str):
        fail(f"field 'image' must be a string, got {_type(image)}")
    if not image.strip():
        fail("field 'image' is empty")
    # conversations
    if "conversations" not in rec:
        fail("missing field 'conversations'")
    conv = rec["conversations"]
    if not isinstance(conv, list):
        fail(f"field 'conversations' must be an array, got {_type(conv)}")
    if not conv:
        fail("empty conversation")
    if len(conv) > MAX_TURNS:
        fail(f"conversation has {len(conv)} turns, more than the limit of {MAX_TURNS}")
    turns = []
    for t, turn in enumerate(conv, start=1):
        if not isinstance(turn, dict):
            fail(f"turn {t} must be an object, got {_type(turn)}")
        for key in ("from", "value"):
            if key not in turn:
                fail(f"turn {t}: missing field '{key}'")
        who, value = turn["from"], turn["value"]
        if not isinstance(who, str):
            fail(f"turn {t}: field 'from' must be a string, got {_type(who)}")
        if who not in SPEAKERS:
            fail(f"turn {t}: unknown speaker {who!r}, expected 'human' or 'gpt'")
        expected = SPEAKERS[(t - 1) % 2]
        if who != expected:
            fail(f"turn {t} is from {who!r}, expected {expected!r}")
        if not isinstance(value, str):
            fail(f"turn {t}: field 'value' must be a string, got {_type(value)}")
        if not value.strip():
            fail(f"turn {t} has an empty value")
        if len(value) > MAX_TURN_CHARS:
            fail(f"turn {t} has {len(value):,} characters, more than the limit of "
                 f"{MAX_TURN_CHARS:,}")
        if IMAGE_TOKEN in value and t != 1:
            fail(f"turn {t} holds {IMAGE_TOKEN!r}; only the first human turn may")
        if value.count(IMAGE_TOKEN) > 1:
            fail(f"turn {t} holds {IMAGE_TOKEN!r} {value.count(IMAGE_TOKEN)} times, expected once")
        turns.append({"from": who, "value": value})
    if IMAGE_TOKEN not in turns[0]["value"]:
        fail(f"the first human turn has no {IMAGE_TOKEN!r} token")
    if len(turns) % 2:
        fail(f"conversation ends with a 'human' turn (turn {len(turns)}), expected a 'gpt' answer")
    n_pairs = len(turns) // 2
    # meta / turn kinds
    meta = rec.get("meta", {})
    if meta is None:
        meta = {}
    if not isinstance(meta, dict):
        fail(f"field 'meta' must be an object, got {_type(meta)}")
    meta = dict(meta)
    kinds = meta.get("turn_kinds")
    if kinds is None:
        idx = find_action_pair(turns, action_re)
        if idx is None:
            fail("no action turn: no human question matches the action-question pattern "
                 f"/{action_re.pattern}/ (config: action_question)")
        kinds = [ACTION if k == idx else OTHER for k in range(n_pairs)]
    else:
        if not isinstance(kinds, list) or not all(isinstance(k, str) for k in kinds):
            fail("meta.turn_kinds must be an array of strings")
        if len(kinds) != n_pairs:
            fail(f"meta.turn_kinds has {len(kinds)} entries for {n_pairs} human/gpt pairs")
        n_action = kinds.count(ACTION)
        if n_action != 1:
            fail(f"meta.turn_kinds has {n_action} 'action' entries, expected exactly one")
        kinds = list(kinds)
    meta["turn_kinds"] = kinds
    problem = checker.problem(image)
    if problem:
        fail(problem)
    return {"id": rid, "image": PurePosixPath(image).as_posix(), "conversations": turns,
            "meta": meta}


def load_dataset(jsonl_path: str | Path, images_dir: str | Path,
                 action_re: re.Pattern | None = None) -> list[dict]:
    """Read and validate a conversation file: the one reader every stage uses."""
    return validate_records(read_records(jsonl_path), jsonl_path, images_dir, action_re)


# ----------------------------------------------------------------------------- accessors
def action_pair_index(record: dict, action_re: re.Pattern | None = None) -> int:
    """Index (0-based, in human/gpt pairs) of the action turn: from ``meta.turn_kinds``, else
    from the action-question matcher."""
    kinds = (record.get("meta") or {}).get("turn_kinds")
    if kinds is not None:
        return kinds.index(ACTION)
    idx = find_action_pair(record["conversations"], action_re or config.action_question_regex())
    if idx is None:
        raise ValueError(f"record {record.get('id')!r} has no action turn")
    return idx


def pairs(record: dict) -> list[tuple[str, str]]:
    """The (question, answer) pairs of a record, in order."""
    conv = record["conversations"]
    return [(conv[i]["value"], conv[i + 1]["value"]) for i in range(0, len(conv) - 1, 2)]


def action_turn(record: dict) -> tuple[str, str]:
    """(question, answer) of the action turn (the question may hold ``<image>`` if first)."""
    return pairs(record)[action_pair_index(record)]


def write_records(path: str | Path, records: Iterable[dict]) -> int:
    """Write records as JSON Lines, atomically; returns the count."""
    return io.write_jsonl(path, records)


def copy_images(records: Iterable[dict], src_images: str | Path, dst_images: str | Path) -> int:
    """Copy each distinct ``image`` of ``records`` from ``src_images`` to ``dst_images``,
    keeping relative paths; returns the number of files copied."""
    n = 0
    for image in dict.fromkeys(r["image"] for r in records):
        dst = Path(dst_images) / image
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(Path(src_images) / image, dst)
        n += 1
    return n


# ----------------------------------------------------------------------------- CLI
def validate_main(args, ctx) -> int:
    """``validate-data FILE --images DIR [--config CFG]``: prints ``ok: N records``."""
    records = load_dataset(args.file, args.images, ctx.action_regex)
    print(f"ok: {len(records)} records")
    return 0
