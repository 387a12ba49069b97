"""``python -m socialnav_moe probe-lm``: what a pretrained language model reasons, text only.

The smoke/tiny profiles pretrain each language model on the corpus dialogues (``pretrain-lm``)
before Step I. This probe asks that causal LM, without any image, the action question of every
test dialogue after the *annotated* earlier answers (perception, prediction, norms), with the
chat template and greedy decoding, and scores the parsed action like the evaluation does
(:func:`socialnav_moe.evaluate.actions.score`). It is the reasoning half of the task on its own:
a VLM fed the same annotated history (``truth_history_action_accuracy``) starts from it, and its
own-history accuracy cannot pass what it reaches here by much.

Output ``OUT`` (JSON, written atomically): ``action_accuracy``, ``direction_accuracy``,
``speed_accuracy``, ``n``, ``left_out``, the ``lm`` folder and ``seconds``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path


def greedy_answer(lm, tokenizer, messages: list[dict], max_new_tokens: int = 24) -> str:
    """The LM's greedy answer to the last user turn of ``messages``."""
    import torch

    inputs = tokenizer.apply_chat_template(messages, add_generation_prompt=True, return_tensors="pt",
                                           return_dict=True)
    with torch.no_grad():
        out = lm.generate(**inputs, max_new_tokens=max_new_tokens, do_sample=False,
                          pad_token_id=tokenizer.pad_token_id)
    return tokenizer.decode(out[0, inputs["input_ids"].shape[1]:], skip_special_tokens=True)


def probe(lm, tokenizer, records: list[dict], *, log=sys.stderr) -> dict:
    """Action accuracy of ``lm`` from the annotated earlier answers of ``records`` (the prompt
    of :func:`socialnav_moe.data.records.action_prompt`, as the evaluation's ground-truth history)."""
    from socialnav_moe.data.records import action_prompt
    from socialnav_moe.evaluate.actions import parse_action, score

    predicted, truth = [], []
    for i, rec in enumerate(records):
        predicted.append(parse_action(greedy_answer(lm, tokenizer, action_prompt(rec))))
        action = (rec.get("meta") or {}).get("action") or {}
        truth.append((action.get("direction"), action.get("speed")))
        if log is not None and ((i + 1) % 50 == 0 or i + 1 == len(records)):
            print(f"probe-lm: {i + 1}/{len(records)} dialogues", file=log, flush=True)
    s = score(predicted, truth)
    return {"action_accuracy": s["exact"], "direction_accuracy": s["direction"],
            "speed_accuracy": s["speed"], "n": s["n"], "left_out": s["left_out"]}


def main(args, ctx) -> int:
    from transformers import AutoTokenizer

    from socialnav_moe import io, tracking
    from socialnav_moe.data.records import load_split
    from socialnav_moe.train.lm_pretrain import load_lm

    records = load_split(args.data, args.split, ctx.action_regex)
    tokenizer = AutoTokenizer.from_pretrained(str(args.tokenizer))
    lm = load_lm(args.lm).eval()
    t0 = time.perf_counter()
    result = {**probe(lm, tokenizer, records), "lm": str(args.lm), "split": args.split,
              "seconds": round(time.perf_counter() - t0, 2)}
    io.write_json(args.out, result)
    with tracking.run("probe_lm", ctx.profile, params={"lm": args.lm, "split": args.split},
                      recipe=Path(args.lm).parent.name) as ml:
        ml.log_metrics({k: float(v) for k, v in result.items() if isinstance(v, (int, float))})
    print(f"probe-lm {args.lm}: action accuracy {result['action_accuracy']:.3f} from the annotated "
          f"earlier answers of {result['n']} {args.split} dialogues; wrote {args.out}", file=sys.stderr)
    return 0
