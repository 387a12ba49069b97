"""A fake results tree for the report tests, following the evaluation stage's contract:
``run_dir(profile, recipe, seed)/{metrics.json, predictions.jsonl}``, ``rft.json`` beside the
RFT model, the test set with ``meta.action`` / ``meta.acceptable``, and the dataset report."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import yaml

from socialnav_moe import config

ROOT = Path(__file__).resolve().parents[1]
PROFILE = "smoke"
SEEDS = [0, 1, 2]
ABLATIONS = {
    "table1_efficiency": [{}],
    "table2_accuracy": [{"dataset": "original"}, {"dataset": "augmented"}],
    "table3_slm": [{"slm": "phi", "rft": "none"}],
    "table4_topk": [{"rft": "none", "moe": {"experts": 4, "top_k": 1}},
                    {"rft": "none", "moe": {"experts": 4, "top_k": 2}}],
    "table5_vision": [{"vision": "siglip", "rft": "none"}],
    "table6_vision_training": [{"vision_frozen": True, "rft": "none"}],
    "table7_rft": [{"rft": "gspo-ssr"}],
    "table8_reward": [{"rft": "gspo-ssr"}],
    "table9_turns": [{"rft": "none", "turns": "multi"}, {"rft": "gspo-ssr", "turns": "multi"}],
}
TEST = [  # (direction, speed, acceptable)
    ("move forward", "moderate", [["move forward", "moderate"], ["move forward", "fast"]]),
    ("stop", "slow", [["stop", "slow"]]),
    ("slight right", "slow", [["slight right", "slow"], ["move forward", "slow"]]),
    ("turn left", "moderate", [["turn left", "moderate"]]),
    ("slight left", "fast", [["slight left", "fast"], ["slight left", "moderate"]]),
    ("turn right", "slow", [["turn right", "slow"]]),
]
SAY = {"move forward": "move forward", "stop": "stop", "slight right": "make a slight right turn",
       "slight left": "make a slight left turn", "turn left": "turn left", "turn right": "turn right"}


def write_config(tmp: Path, seeds=SEEDS) -> Path:
    cfg = yaml.safe_load((ROOT / "config.yaml").read_text())
    cfg["profile"] = PROFILE
    cfg["profiles"][PROFILE]["seeds"] = list(seeds)
    cfg["ablations"] = ABLATIONS
    path = tmp / "config.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def sentence(direction: str, speed: str) -> str:
    return f"The robot should {SAY[direction]} at a {speed} pace." if direction != "stop" else "The robot should stop."


def metrics_for(recipe: config.Recipe, seed: int, n: int) -> dict:
    """Crafted numbers: RFT > no RFT, augmented > original, top-1 > top-2, plus seed noise."""
    base = 0.40 + 0.05 * (recipe.rft != "none") + 0.03 * (recipe.dataset == "augmented") - 0.04 * (recipe.top_k > 1)
    jitter = 0.004 * (seed - 1)
    text = {k: base + d + jitter for k, d in (("bertscore_p", 0.02), ("bertscore_r", 0.0), ("bertscore_f1", 0.01),
                                              ("sbert_cos", 0.2), ("sms", 0.1))}
    return {**text, "params_total": 1_200_000 * recipe.experts, "params_active": 1_200_000, "fps": 20.0 + seed,
            "action_accuracy": 0.5 + jitter, "direction_accuracy": 0.6, "speed_accuracy": 0.7,
            "unparseable_rate": 0.0, "acceptable_rate": 0.6 + jitter, "collision_rate": 0.1, "intrusion_rate": 0.05,
            "group_cut_rate": 0.0, "recipe": recipe.slug, "seed": seed, "profile": PROFILE, "n": n,
            "truth_history_action_accuracy": 0.8 + jitter,
            # per scene: a shared scene effect around the recipe's mean (paired comparisons)
            "per_record": {"id": [f"test-{i:04d}" for i in range(n)],
                           "sms": [text["sms"] + 0.01 * (i - (n - 1) / 2) for i in range(n)],
                           "action": [int(i % 2 == 0 or recipe.rft != "none") for i in range(n)]}}


def predictions_for(recipe: config.Recipe, seed: int) -> list[dict]:
    rows = []
    for i, (direction, speed, _) in enumerate(TEST):
        # RFT models get the annotated action; the others are off on every other image
        if recipe.rft == "none" and i % 2:
            direction, speed = ("stop", "slow") if direction != "stop" else ("move forward", "fast")
        elif recipe.rft != "none" and i in (2, 3):  # one acceptable alternative, one not acceptable
            direction = "move forward" if i == 2 else "slight left"
        pred = sentence(direction, speed)
        row = {"id": f"test-{i:04d}", "image": f"test-{i:04d}.png", "question": "What should the robot do next?",
               "reference": sentence(*TEST[i][:2]), "prediction": pred, "seconds": 0.01,
               "turns": [{"kind": "perception", "question": "What do you see?", "answer": "people"},
                         {"kind": "action", "question": "What should the robot do next?", "answer": pred}]}
        if recipe.experts > 1:
            share = np.full(recipe.experts, 1.0 / recipe.experts)
            share[seed % recipe.experts] += 0.1
            row["routing"] = {"perception": list(share / share.sum()), "action": list(np.roll(share, 1) / share.sum())}
        rows.append(row)
    return rows


def write_test_set(root: Path) -> None:
    from PIL import Image
    folder = root / config.data_dir(PROFILE, "original")
    (folder / "images").mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(0)
    with open(folder / "test.jsonl", "w") as fh:
        for i, (direction, speed, ok) in enumerate(TEST):
            Image.fromarray(rng.integers(0, 255, (32, 32, 3), dtype=np.uint8)).save(folder / "images" / f"test-{i:04d}.png")
            rec = {"id": f"test-{i:04d}", "image": f"test-{i:04d}.png",
                   "conversations": [{"from": "human", "value": "<image>\nWhat should the robot do next?"},
                                     {"from": "gpt", "value": sentence(direction, speed)}],
                   "meta": {"action": {"direction": direction, "speed": speed}, "acceptable": ok,
                            "turn_kinds": ["action"]}}
            fh.write(json.dumps(rec) + "\n")


def write_dataset_report(out: Path) -> None:
    from PIL import Image
    (out / "figures").mkdir(parents=True, exist_ok=True)
    (out / "tables").mkdir(parents=True, exist_ok=True)
    for name in ("dataset_examples.png", "augmentations.png"):
        Image.fromarray(np.full((20, 40, 3), 120, dtype=np.uint8)).save(out / "figures" / name)
    (out / "tables" / "dataset_stats.md").write_text(
        "# Dataset statistics\n\n## size\n\n| size | train | test |\n|---|---|---|\n| samples | 24 | 6 |\n")


def build_tree(root: Path, seeds=SEEDS) -> tuple[Path, dict]:
    """Config, results and dataset report under ``root`` (the working directory of the test)."""
    cfg_path = write_config(root, seeds)
    cfg = config.load(cfg_path)
    for recipe in config.all_recipes(cfg):
        for seed in seeds:
            run = root / config.run_dir(PROFILE, recipe, seed)
            run.mkdir(parents=True, exist_ok=True)
            (run / "metrics.json").write_text(json.dumps(metrics_for(recipe, seed, len(TEST))))
            with open(run / "predictions.jsonl", "w") as fh:
                fh.writelines(json.dumps(r) + "\n" for r in predictions_for(recipe, seed))
            if recipe.rft != "none":
                greedy = {"hard": 0.1 + seed * 0.01, "char": 0.3, "ssr": 0.4}
                after = {k: v + 0.05 for k, v in greedy.items()}
                (run.parent / "rft.json").write_text(json.dumps(
                    {"reward": recipe.rft_reward, "reward_before": {"greedy": greedy},
                     "reward_after": {"greedy": after}, "groups_with_reward_spread": 0.5 + 0.1 * seed}))
    final = config.final_recipe(cfg)
    for seed in seeds:  # the SFT-only evaluation of the final recipe (optional input)
        sft = root / config.run_dir(PROFILE, final, seed).parent.parent / "metrics.json"
        sft.write_text(json.dumps({**metrics_for(final, seed, len(TEST)), "sms": 0.3 + 0.001 * seed}))
        blank = root / config.run_dir(PROFILE, final, seed) / config.BLANK_IMAGES  # the same, blank images
        blank.mkdir()
        (blank / "metrics.json").write_text(json.dumps({**metrics_for(final, seed, len(TEST)),
                                                        "action_accuracy": 0.125}))
    claude = root / config.results_root(PROFILE) / "baselines" / "claude"  # an outside model, one run
    claude.mkdir(parents=True)
    (claude / "metrics.json").write_text(json.dumps({"sms": 0.2, "bertscore_p": -0.1, "fps": 0.1}))
    with open(claude / "predictions.jsonl", "w") as fh:
        fh.writelines(json.dumps({**r, "prediction": "The robot should stop."}) + "\n"
                      for r in predictions_for(final, 0))
    tower = root / config.results_root(PROFILE) / final.vision / "pretrain_vision"
    tower.mkdir(parents=True)
    (tower / "probe.json").write_text(json.dumps({"constant_answer_accuracy": 0.2, "probe_action_accuracy": 0.35}))
    lm = root / config.results_root(PROFILE) / final.slm / "pretrain_lm_probe.json"   # probe-lm
    lm.parent.mkdir(parents=True, exist_ok=True)
    lm.write_text(json.dumps({"action_accuracy": 0.55, "direction_accuracy": 0.6, "n": len(TEST)}))
    write_test_set(root)
    write_dataset_report(root / "reports" / PROFILE)
    return cfg_path, cfg


def log_training_runs(cfg: dict, seeds=SEEDS) -> None:
    """Loss histories of the final recipe's stages (RFT: reward and KL as GRPOTrainer logs them,
    and a loss the figure must not show) in the (already initialised) MLflow store."""
    from socialnav_moe import tracking
    from socialnav_moe.report.curves import stage_tags

    final = config.final_recipe(cfg)
    for rule, tag in stage_tags(final):
        for seed in seeds if rule != "align" else [0]:
            with tracking.run(rule, PROFILE, recipe=tag, seed=seed) as ml:
                for step in range(5):
                    ml.log_metric("loss", 3.0 / (step + 1) + 0.1 * seed, step=step)
                    if rule == "rft":
                        ml.log_metric("reward", 0.5 + 0.05 * step, step=step)
                        ml.log_metric("kl", 0.01 * step, step=step)
