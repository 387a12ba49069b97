"""Off-the-shelf API models (the paper's GPT-4o and Claude) as baselines, through any
OpenAI-compatible chat-completions endpoint (the ``openai`` package).

The protocol is :mod:`socialnav_moe.evaluate.predict`'s: every question of a test dialogue in
order, the model's own earlier answers in the context (``turns="single"``: the action question
alone), the image sent inline with the first question as a base64 PNG data URL, temperature 0.
The output is the same ``predictions.jsonl`` (``score`` reads it); ``seconds`` is the wall time
of the action turn's request, ``system.params_total`` the configured estimate (or null).

A baseline is named in ``config.yaml`` (``baselines:``: ``name``, ``base_url``, ``model``,
``api_key_env``, optional ``max_tokens``, ``timeout_s``, ``params_total``); the API key is read
from the environment variable ``api_key_env`` only, and never logged or written.
"""

from __future__ import annotations

import base64
import dataclasses
import io
import os
import sys
import time
from pathlib import Path
from typing import Mapping

from socialnav_moe.errors import InputError
from socialnav_moe.settings import BaselineSettings


def baseline_settings(entries: Mapping[str, BaselineSettings], name: str | None, **overrides) -> BaselineSettings:
    """The ``baselines`` entry called ``name`` (``entries``: the settings' ``baselines``) with the
    non-None ``overrides`` applied."""
    if name is not None and name not in entries and not overrides.get("base_url"):
        raise InputError("config", f"no baseline named {name!r} (known: {sorted(entries)})",
                         record="baselines")
    known = dataclasses.asdict(entries[name]) if name in entries else {}
    out = {**known, "name": name, **{k: v for k, v in overrides.items() if v is not None}}
    for key in ("base_url", "model", "api_key_env"):
        if not out.get(key):
            raise InputError("config", f"baseline {name!r} has no {key!r}", record="baselines")
    return BaselineSettings(**out)


def data_url(image) -> str:
    """A PIL image as a ``data:image/png;base64,...`` URL."""
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode("ascii")


def make_client(settings: BaselineSettings):
    """An ``openai.OpenAI`` client; the key comes from ``$api_key_env``."""
    from openai import OpenAI

    key = os.environ.get(settings.api_key_env)
    if not key:
        raise InputError("environment", f"variable {settings.api_key_env} (the API key of "
                         f"baseline {settings.name!r}) is not set")
    return OpenAI(base_url=settings.base_url, api_key=key, timeout=settings.timeout_s,
                  max_retries=2)


def user_message(question: str, image_url: str | None = None) -> dict:
    """A user turn; the first carries the image part after the question text."""
    if image_url is None:
        return {"role": "user", "content": question}
    return {"role": "user", "content": [{"type": "text", "text": question},
                                        {"type": "image_url", "image_url": {"url": image_url}}]}


def ask(client, settings: BaselineSettings, messages: list[dict]) -> str:
    """One greedy chat completion: the assistant's answer text."""
    reply = client.chat.completions.create(model=settings.model, messages=messages,
                                           temperature=0, max_tokens=settings.max_tokens)
    return (reply.choices[0].message.content or "").strip()


def _redacted(text: str, settings: BaselineSettings) -> str:
    key = os.environ.get(settings.api_key_env) or ""
    return text.replace(key, "***") if key else text


def predict_record(client, settings: BaselineSettings, record: dict, image, turns: str = "multi") -> dict:
    """The prediction row of one record (the format of ``predict``)."""
    import openai

    from socialnav_moe.data.snei import ACTION
    from socialnav_moe.evaluate.predict import dialogue_questions

    messages: list[dict] = []
    said, seconds = [], 0.0
    for t, (kind, question, reference) in enumerate(dialogue_questions(record, turns)):
        messages.append(user_message(question, data_url(image) if t == 0 else None))
        start = time.perf_counter()
        try:
            answer = ask(client, settings, messages)
        except openai.OpenAIError as exc:  # a client or server failure: one clear line
            msg = _redacted(str(exc).splitlines()[0] if str(exc) else type(exc).__name__, settings)
            raise InputError(settings.base_url, f"API request failed: {msg}",
                             record=record["id"]) from None
        if kind == ACTION:
            seconds = time.perf_counter() - start
        messages.append({"role": "assistant", "content": answer})
        said.append({"kind": kind, "question": question, "answer": answer, "reference": reference})
    act = next(x for x in said if x["kind"] == ACTION)
    row = {"id": record["id"], "image": record["image"], "question": act["question"],
           "reference": act["reference"], "prediction": act["answer"], "turns": said,
           "seconds": seconds}
    if record.get("meta"):
        row["meta"] = record["meta"]
    return row


def system_info(settings: BaselineSettings, turns: str, blank_images: bool) -> dict:
    """What produced the predictions (no key, only the name of its variable)."""
    import platform

    return {"model": f"api:{settings.name or settings.model}", "api_model": settings.model,
            "base_url": settings.base_url, "params_total": settings.params_total,
            "params_active": settings.params_total, "turns": turns, "cache": False,
            "batch_size": 1, "blank_images": bool(blank_images),
            "hardware": {"device": "api", "platform": platform.platform()}}


def run(settings: BaselineSettings, data_dir: str | Path, *, split: str = "test", turns: str = "multi",
        blank_images: bool = False, limit: int | None = None, action_re=None,
        client=None) -> list[dict]:
    """Prediction rows of the split's records (the first ``limit``) from the API model."""
    from socialnav_moe.data.records import load_split
    from socialnav_moe.evaluate.predict import load_images

    records = load_split(data_dir, split, action_re)[:limit]
    client = client or make_client(settings)
    images = load_images(records, Path(data_dir) / "images", blank_images)
    info = system_info(settings, turns, blank_images)
    return [{**predict_record(client, settings, rec, img, turns), "system": info}
            for rec, img in zip(records, images)]


def main(args, ctx) -> int:
    """``baseline``: an API model's predictions.jsonl on a split."""
    from socialnav_moe.io import write_jsonl

    known = ctx.settings.baselines if ctx.settings else {}
    settings = baseline_settings(known, args.name, base_url=args.base_url, model=args.api_model,
                                 api_key_env=args.api_key_env, max_tokens=args.max_tokens)
    rows = run(settings, args.data, split=args.split, turns=args.turns,
               blank_images=args.blank_images, limit=args.limit,
               action_re=ctx.action_regex)
    write_jsonl(args.out, rows)
    mean = sum(r["seconds"] for r in rows) / len(rows)
    print(f"baseline {settings.name}: {len(rows)} records, action-turn FPS "
          f"{(1 / mean if mean > 0 else float('nan')):.3f} -> {args.out}", file=sys.stderr)
    return 0
