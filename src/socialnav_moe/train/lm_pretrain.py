"""``python -m socialnav_moe pretrain-lm``: a tiny language model's own pretraining (smoke/tiny).

The paper's SLMs (Phi-2, Qwen1.5, StableLM-2) come pretrained on web text; the smoke/tiny
profiles build theirs from configs, so each architecture is pretrained here once, before Step I,
on generated text: the five-turn dialogues of the pretraining corpus's scenes (text only, never
a fine-tuning or test scene; ``captions.jsonl`` ``conversations``), with the chat template and
the loss on the assistant answers, as SFT later trains (TRL's ``SFTTrainer`` on the causal LM
alone, :func:`socialnav_moe.train.common.train`). It is the stand-in for what a real SLM brings:
the language of the scenes and how an answer follows from what the earlier ones state.

Model: ``model.build.build_lm`` (``PhiForCausalLM`` / ``Qwen2ForCausalLM`` /
``StableLmForCausalLM``) of the profile's text sizes and the stage's tokenizer
(``--tokenizer``). Settings: ``profiles.<p>.train.pretrain_lm``.

Output: ``OUT/`` (written atomically): the causal LM (``save_pretrained``, safetensors) that
``align --lm OUT`` puts into the VLM (``model.build.load_lm_into``), and ``loss.csv``.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from socialnav_moe.errors import InputError
from socialnav_moe.train.rows import corpus_dialogue_rows


def load_lm(path: str | Path):
    """The causal LM a ``pretrain-lm`` run saved (safetensors only)."""
    from transformers import AutoModelForCausalLM

    path = Path(path)
    if not (path / "model.safetensors").is_file():
        raise InputError(path, "no pretrained language model (expected model.safetensors; run pretrain-lm)")
    return AutoModelForCausalLM.from_pretrained(str(path), use_safetensors=True)


def main(args, ctx) -> int:
    from transformers import AutoTokenizer

    from socialnav_moe.io import atomic_path
    from socialnav_moe.model.build import build_lm
    from socialnav_moe.train import common

    job = common.start_job(args, ctx, "pretrain_lm")
    if job.settings.pretrain_lm is None or job.settings.model.text is None:
        raise InputError(ctx.config_file, f"profile {job.profile!r} has no train.pretrain_lm "
                         "(only the smoke/tiny profiles build and pretrain their language models)")
    stage = job.stage_settings()
    tok_dir = Path(args.tokenizer)
    if not (tok_dir / "tokenizer.json").is_file() and not (tok_dir / "tokenizer_config.json").is_file():
        raise InputError(tok_dir, "no tokenizer (run the tokenizer stage first)")
    tokenizer = AutoTokenizer.from_pretrained(str(tok_dir))
    rows = corpus_dialogue_rows(args.corpus, stage.max_samples)
    lm = build_lm(args.slm, job.settings.model.sizes(), tokenizer, job.seed)
    counts = common.trainable_counts(lm)
    job.timer.mark("data")
    params = {"stage": dataclasses.asdict(stage), "slm": args.slm, "seed": job.seed, "samples": len(rows),
              "threads": job.threads, **counts, "inputs": {"tokenizer": args.tokenizer, "corpus": args.corpus}}
    with job.run(params, args.slm) as ml:
        job.timer.mark("start")
        losses = common.train(lm, tokenizer, rows, stage, job.seed, ml=ml, timer=job.timer,
                              max_steps=args.max_steps)
        with atomic_path(args.out, is_dir=True) as tmp:
            lm.save_pretrained(tmp, safe_serialization=True)
            (Path(tmp) / "loss.csv").write_text("step,loss\n" + "".join(f"{s},{v:.6f}\n" for s, v in losses))
        job.timer.mark("save")
        times = job.timer.report("pretrain_lm", ml)
    first, last = (losses[0][1], losses[-1][1]) if losses else (float("nan"), float("nan"))
    print(f"pretrain-lm {args.slm}: {len(rows)} dialogues, {len(losses)} steps, loss {first:.3f} -> "
          f"{last:.3f}, {counts['parameters']} parameters; {times['total']:.0f}s -> {args.out}", file=sys.stderr)
    return 0
