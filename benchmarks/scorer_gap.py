"""How far apart are the SSR reward's scorer and the evaluation's BERTScore? (issue 14, item 3)

    OMP_NUM_THREADS=1 python benchmarks/scorer_gap.py [--profile tiny] [--scenes 100]
        [--out benchmarks/results/scorer_gap.json]

In the tiny profile both are the bundled all-MiniLM-L6-v2, the SSR reward (eq. 10) at the layer
``metrics.ssr_layers`` (raw F1, as RFT uses it) and the evaluation's BERTScore-F1 at
``eval.bertscore_layers`` (rescaled with the evaluation's baseline). If they ranked answers
alike, GSPO+SSR would be trained on its own grade. For ``--scenes`` generated test scenes, every
one of the 16 possible action answers (the generator's wording) is scored against the scene's
annotated answer by both; reported: the Pearson and Spearman correlation over all pairs, the
mean per-scene Spearman correlation over the 15 wrong answers (how alike they rank the mistakes),
and the share of scenes where both put the same wrong answer first.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "benchmarks" / "results" / "scorer_gap.json"


def action_answers() -> list[tuple[str, str]]:
    """Every (direction, speed) the generator writes, with its answer sentence."""
    from socialnav_moe.data import conversations as C
    from socialnav_moe.data.scene_model import DIRECTIONS, SPEEDS

    rng = np.random.default_rng(0)
    acts = [("stop", "slow")] + [(d, s) for d in DIRECTIONS if d != "stop" for s in SPEEDS]
    return [(f"{d} / {s}", C.action_sentence((d, s), rng)) for d, s in acts]


def references(profile: str, n: int) -> list[str]:
    """The annotated action answers of the first ``n`` test scenes of the profile's generator."""
    from socialnav_moe import config
    from socialnav_moe.data import synth
    from socialnav_moe.data.snei import action_turn
    from socialnav_moe.settings import profile_settings

    data = profile_settings(config.load(ROOT / "config.yaml"), profile).data
    taken: set = set()
    refs = []
    for i in range(data.n_train + n):
        scene, rng = synth.draw_scene(data.seed, synth.FINETUNE, i, taken)
        taken.add(synth.scene_key(scene))
        if i >= data.n_train:
            refs.append(action_turn(synth.finetune_record(scene, rng, f"test-{i}", data.annotator))[1])
    return refs


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    ra, rb = np.argsort(np.argsort(a)), np.argsort(np.argsort(b))
    return float(np.corrcoef(ra, rb)[0, 1])


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="tiny")
    ap.add_argument("--scenes", type=int, default=100)
    ap.add_argument("--out", default=str(OUT))
    args = ap.parse_args(argv)

    import torch

    from socialnav_moe import config
    from socialnav_moe.evaluate import score
    from socialnav_moe.evaluate.metrics import bertscore
    from socialnav_moe.settings import profile_settings
    from socialnav_moe.train.rft.rewards import ssr_reward

    torch.set_num_threads(1)
    t0 = time.perf_counter()
    ps = profile_settings(config.load(ROOT / "config.yaml"), args.profile)
    ssr, ev = ps.metrics, ps.eval
    answers = action_answers()
    refs = references(args.profile, args.scenes)
    cands = [a for _ in refs for _, a in answers]
    pair_refs = [r for r in refs for _ in answers]
    reward = np.array(ssr_reward(cands, pair_refs, model=ssr.ssr_model, num_layers=ssr.ssr_layers))
    layers = score.bertscore_layers(ev)
    base = score.rescale_baseline(ev.bertscore_model, layers, ev.baseline_pairs) if ev.rescale_with_baseline else None
    graded = np.array(bertscore(cands, pair_refs, ev.bertscore_model, layers, base)["f"])
    k = len(answers)
    per_scene, same_first = [], []
    for i, ref in enumerate(refs):
        wrong = [j for j, (_, a) in enumerate(answers) if a != ref]
        r, g = reward[i * k:(i + 1) * k][wrong], graded[i * k:(i + 1) * k][wrong]
        per_scene.append(spearman(r, g))
        same_first.append(int(np.argmax(r) == np.argmax(g)))
    result = {
        "profile": args.profile, "scenes": len(refs), "answers_per_scene": k,
        "ssr": {"model": ssr.ssr_model, "layer": ssr.ssr_layers, "rescaled": False},
        "evaluation": {"model": ev.bertscore_model, "layer": layers, "rescaled": base is not None},
        "same_scorer": (ssr.ssr_model, ssr.ssr_layers) == (ev.bertscore_model, layers),
        "pearson_all_pairs": round(float(np.corrcoef(reward, graded)[0, 1]), 4),
        "spearman_all_pairs": round(spearman(reward, graded), 4),
        "spearman_wrong_answers_mean": round(float(np.mean(per_scene)), 4),
        "same_best_wrong_answer": round(float(np.mean(same_first)), 4),
        "ssr_mean": round(float(reward.mean()), 4), "evaluation_mean": round(float(graded.mean()), 4),
        "seconds": round(time.perf_counter() - t0, 1),
        "command": "python benchmarks/scorer_gap.py" + ("" if argv is None else " " + " ".join(argv)),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"scorer gap ({args.profile}): SSR {ssr.ssr_model} layer {ssr.ssr_layers} vs evaluation "
          f"{ev.bertscore_model} layer {layers}: Pearson {result['pearson_all_pairs']}, Spearman "
          f"{result['spearman_all_pairs']}, wrong answers ranked alike (mean Spearman) "
          f"{result['spearman_wrong_answers_mean']}, same best wrong answer {result['same_best_wrong_answer']}"
          f" -> {args.out}", file=sys.stderr)
    return result


if __name__ == "__main__":
    main()
