"""The GPU check, ready to run on a CUDA machine (issue 15, item 6).

    python benchmarks/gpu_bench.py [--out benchmarks/results/gpu.json] [--skip-smoke] [--skip-chain]
    python benchmarks/gpu_bench.py --device cpu --tiny --skip-smoke --skip-chain   # the script's own check

1. **Smoke profile on the GPU**: the smoke profile's Table I chain (every stage of the final
   recipe) in a temporary copy of the workflow, timed; it fails loudly if a stage breaks on CUDA.
2. **Action-turn FPS at batch size 1** of a paper-size model (the final recipe's architecture
   from the checkpoints' published configs, :mod:`socialnav_moe.analysis.sizes`) with random
   weights in bf16, no download: one frame's dialogue context (its image tokens and about 300
   tokens of earlier turns) is prefilled once, then each timed action turn feeds the action
   question (16 tokens) on that key/value cache and decodes 16 tokens greedily. Warm-up turns
   first, ``torch.cuda.synchronize`` around each timed turn. FPS = 1 / mean seconds per turn,
   the paper's Table I measure (its 1.709 FPS were on its own hardware).
3. **One tiny seed-0 chain on the GPU**: the tiny profile's final recipe for seed 0, from an
   empty ``results/`` (data, tokenizer, tower and language-model pretraining, Step I, SFT, RFT,
   MoE fine-tuning and its evaluation), stopped after ``--chain-budget`` seconds (default 240,
   so that the three parts fit 8 minutes of an H100): each job that finished, with its seconds,
   and whether the chain completed. The CPU's figures for the same jobs are in
   ``benchmarks/results/dag_tiny.json``.

Writes JSON with the card (name, memory, CUDA and torch versions), the smoke chain's seconds
and the FPS figures. ``--tiny`` swaps the paper-size model for a few-layer one of the same
families (for a CPU check of this script).
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CONTEXT_TOKENS, QUESTION_TOKENS, ANSWER_TOKENS = 300, 16, 16


def smoke_chain(device_note: str) -> dict:
    """The smoke profile's Table I chain in a temporary copy of the workflow."""
    from socialnav_moe.checkout import SMOKE_TARGETS, copy_workflow

    with tempfile.TemporaryDirectory() as tmp:
        copy_workflow(ROOT, Path(tmp))
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, "-m", "snakemake", "--cores", "4", "--config",
                              "profile=smoke", "--", *SMOKE_TARGETS], cwd=tmp, capture_output=True,
                             text=True)
        seconds = time.perf_counter() - t0
    if res.returncode != 0:
        raise SystemExit(f"smoke chain failed on {device_note}:\n{res.stderr[-3000:]}")
    return {"targets": SMOKE_TARGETS, "seconds": round(seconds, 1)}


def tiny_chain(budget_s: float, cores: int) -> dict:
    """The tiny profile's seed-0 chain of the final recipe in a temporary copy of the workflow,
    stopped after ``budget_s`` seconds: the jobs that finished (rule, seconds) and whether the
    chain completed."""
    from dag_bench import parse_jobs

    from socialnav_moe import config as C
    from socialnav_moe.checkout import copy_workflow

    final = C.final_recipe(C.load(ROOT / "config.yaml"))
    target = f"{C.run_dir('tiny', final, 0)}/metrics.json"
    with tempfile.TemporaryDirectory() as tmp:
        copy_workflow(ROOT, Path(tmp))
        t0 = time.perf_counter()
        try:
            res = subprocess.run([sys.executable, "-m", "snakemake", "--cores", str(cores), "--config",
                                  "profile=tiny", "--", target], cwd=tmp, capture_output=True, text=True,
                                 timeout=budget_s)
            log, complete = res.stdout + res.stderr, res.returncode == 0
        except subprocess.TimeoutExpired as stopped:
            log = "".join(x.decode() if isinstance(x, bytes) else (x or "") for x in (stopped.stdout, stopped.stderr))
            complete = False
        seconds = time.perf_counter() - t0
    jobs = [{"rule": j["rule"], "output": (j["outputs"] or [""])[0], "seconds": j["seconds"]}
            for j in parse_jobs(log)]
    return {"target": target, "budget_s": budget_s, "seconds": round(seconds, 1), "complete": complete,
            "jobs": jobs}


def paper_model(tiny: bool, device: str, dtype):
    """The final recipe's architecture with transformers' random initialisation (built on the
    CPU in ``dtype``, upcycled there, then moved to ``device``)."""
    import torch

    from socialnav_moe import config as C
    from socialnav_moe.analysis import sizes
    from socialnav_moe.settings import profile_settings

    cfg = C.load(ROOT / "config.yaml")
    final = C.final_recipe(cfg)
    names = profile_settings(cfg, "paper").model.checkpoints
    slm, vision = sizes.published_config(names[final.slm]), sizes.published_config(names[final.vision])
    if tiny:   # the same families, a few layers and narrow: a CPU check of this script
        for c, width in ((slm, 64), (vision, 32)):
            c.num_hidden_layers, c.hidden_size, c.intermediate_size = 2, width, 2 * width
            c.num_attention_heads = 4
        slm.num_key_value_heads, slm.vocab_size, vision.image_size = 4, 1000, 56
    default = torch.get_default_dtype()
    torch.set_default_dtype(dtype)
    try:
        model = sizes.meta_model(slm, vision, (final.experts, final.top_k), device="cpu")
    finally:
        torch.set_default_dtype(default)
    return model.to(device).eval(), final


def action_turn_fps(model, device: str, warmup: int, turns: int) -> dict:
    """Seconds per action turn at batch size 1 on one prefilled dialogue context."""
    import copy

    import torch
    from transformers import DynamicCache

    from socialnav_moe.model.build import family_of, num_image_tokens, select_strategy

    cfg = model.config
    n_img = num_image_tokens(cfg.vision_config, select_strategy(family_of(cfg.vision_config)))
    vocab = cfg.text_config.vocab_size - 1
    gen = torch.Generator().manual_seed(1)
    text = torch.randint(0, vocab - 1, (1, CONTEXT_TOKENS), generator=gen)
    ids = torch.cat([torch.full((1, n_img), cfg.image_token_id), text], dim=1).to(device)
    size = cfg.vision_config.image_size
    pixels = torch.randn(1, 3, size, size, generator=gen).to(device, next(model.parameters()).dtype)
    question = torch.randint(0, vocab - 1, (1, QUESTION_TOKENS), generator=gen).to(device)

    def sync():
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    with torch.no_grad():
        context = DynamicCache()
        model(input_ids=ids, pixel_values=pixels, past_key_values=context, use_cache=True)

        def one_turn() -> float:
            cache = copy.deepcopy(context)
            sync()
            t0 = time.perf_counter()
            out = model(input_ids=question, past_key_values=cache, use_cache=True)
            for _ in range(ANSWER_TOKENS - 1):
                nxt = out.logits[:, -1:].argmax(-1)
                out = model(input_ids=nxt, past_key_values=cache, use_cache=True)
            sync()
            return time.perf_counter() - t0

        for _ in range(warmup):
            one_turn()
        seconds = [one_turn() for _ in range(turns)]
    mean = statistics.mean(seconds)
    return {"image_tokens": n_img, "context_tokens": CONTEXT_TOKENS + n_img,
            "question_tokens": QUESTION_TOKENS, "answer_tokens": ANSWER_TOKENS,
            "turns": turns, "seconds_mean": round(mean, 4),
            "seconds_p90": round(sorted(seconds)[int(0.9 * (len(seconds) - 1))], 4),
            "fps": round(1.0 / mean, 3), "paper_fps": 1.709}


def card(device: str) -> dict:
    import torch

    if not device.startswith("cuda"):
        return {"device": device, "torch": torch.__version__}
    props = torch.cuda.get_device_properties(0)
    return {"device": device, "name": props.name, "memory_gb": round(props.total_memory / 1e9, 1),
            "cuda": torch.version.cuda, "torch": torch.__version__,
            "bf16": torch.cuda.is_bf16_supported()}


def main(argv: list[str] | None = None) -> int:
    import torch

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--tiny", action="store_true", help="a few-layer model (a CPU check of the script)")
    ap.add_argument("--skip-smoke", action="store_true", help="no smoke chain")
    ap.add_argument("--skip-chain", action="store_true", help="no tiny seed-0 chain")
    ap.add_argument("--chain-budget", type=float, default=240, help="seconds for the tiny chain (default 240)")
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--turns", type=int, default=20)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "gpu.json"))
    args = ap.parse_args(argv)
    if args.device.startswith("cuda") and not torch.cuda.is_available():
        print("no CUDA GPU here: nothing measured (run it on a CUDA machine, or --device cpu --tiny)",
              file=sys.stderr)
        return 1
    result = {"card": card(args.device), "tiny": args.tiny}
    if not args.skip_smoke:
        result["smoke_chain"] = smoke_chain(args.device)
    dtype = torch.bfloat16 if args.device.startswith("cuda") else torch.float32
    model, final = paper_model(args.tiny, args.device, dtype)
    result["model"] = {"recipe": final.slug, "dtype": str(dtype).removeprefix("torch."),
                       "params": sum(p.numel() for p in model.parameters())}
    result["action_turn"] = action_turn_fps(model, args.device, args.warmup, args.turns)
    del model
    if not args.skip_chain:
        result["tiny_chain"] = tiny_chain(args.chain_budget, cores=4)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
