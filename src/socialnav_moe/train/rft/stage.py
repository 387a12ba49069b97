"""``python -m socialnav_moe rft``: reinforcement fine-tuning of the SFT model (paper Sec. III-C, IV-A, IV-C).

Starts from the SFT model (``--init``) and optimises its answer to the **action question** of
every training dialogue (the next-step action the paper evaluates):

* **Prompts** (:func:`rft_prompts`): the image and the dialogue up to the action question, with
  the *ground-truth* earlier answers (``--turns multi``, the model's multi-turn context
  ``alpha_t``), or the action question alone (``--turns single``, as a single-turn model was
  trained). The target is the annotated action answer. Rows are TRL's conversational vision
  format: ``{"prompt": [messages], "images": [PIL image], "reference": answer}``.
* **GRPO / GSPO** (``--method grpo|gspo --reward hard|char|ssr``): TRL's ``GRPOTrainer``
  (:func:`grpo_config`). For each prompt a group of ``num_generations`` (G = 8, the paper's
  group size) answers is sampled; each gets the reward R(x, y_i) of eq. 6 (hard), 7 (char) or
  10 (SSR = BERTScore-F1, eqs. 8-9); the advantage is the group-normalised reward of eq. 4
  (``scale_rewards="group"``); the loss is the clipped surrogate of eq. 2 with the KL penalty
  ``beta`` estimated per token as in eq. 5 (TRL's ``exp(ref - logp) - (ref - logp) - 1``)
  against the frozen SFT model. GSPO uses the sequence-level, length-normalised importance
  ratio of eq. 3 (``importance_sampling_level="sequence"``, ``loss_type="grpo"``: the mean over
  the group of one clipped term per response); GRPO uses per-token ratios
  (``importance_sampling_level="token"``, ``loss_type="grpo"``, the DeepSeekMath per-sequence
  token mean), so the two differ only in the ratio, as in the paper's Table VII.
  Each generation batch is split into ``steps_per_generation`` optimiser steps, so all but
  the first step are off-policy and the ratio and its clip matter (with a single on-policy
  step per rollout the ratio is 1 and GRPO and GSPO have the same gradient).
* **DPO** (``--method dpo``, no reward argument): :func:`build_dpo_pairs` samples G answers per
  prompt from the SFT policy; chosen = the annotated answer, rejected = the sample with the
  lowest SSR against it; a prompt whose samples all equal the answer (after
  :func:`~socialnav_moe.train.rft.rewards.normalize`) is skipped, and chosen never equals rejected.
  Then TRL's ``DPOTrainer`` (sigmoid loss, ``dpo_beta``; the paper gives no DPO
  hyper-parameters: we take DPO's own beta = 0.1 and RFT's learning rate and epochs).

Hyper-parameters: ``profiles.<p>.train.rft`` (paper profile: 3 epochs, lr 2e-6, G = 8, Sec.
IV-A; the rest, which the paper does not give, from the GRPO / GSPO papers: beta 0.04, clip
0.2 for token ratios and 3e-4 for sequence ratios, symmetric as eq. 2 writes it, temperature 1). The SSR scorer is
``profiles.<p>.metrics.ssr_model`` at layer ``ssr_layers``.

Output: ``OUT/model/`` (``model.load``), then ``OUT/rft.json``, each written atomically
(``OUT`` itself is not replaced: the MoE stage's ``OUT/moe-e<E>k<K>/`` folders live beside
them). ``rft.json``: method, reward, steps, the wall and CPU time split (start-up, data,
generation, reward, other rollout forwards, update, trainer set-up, the before/after
evaluation, save; also per step), the number of prompts, the DPO pairs built and skipped,
the per-step log, the share of groups with a reward spread (:func:`reward_spread_share`), and
the **mean reward before and after** on held-out prompts (the action turns of the validation
split, the test split's only for a data set without one (real SNEI),
``eval_prompts`` of them, all when unset; never trained on): greedy answers scored by all three
rewards, and ``eval_samples`` sampled answers per prompt (training temperature, fixed seed)
scored by the run's reward (DPO: SSR). One MLflow run (rule ``rft``) with the settings
as parameters and, per step, TRL's logged metrics (reward mean and std, KL, clip fractions,
completion length, loss, ...).

Layout: this module is the CLI handler (:func:`main`); the prompts are in
:mod:`~socialnav_moe.train.rft.base`, the settings in :class:`socialnav_moe.settings.RFTSettings`, the rewards in
:mod:`~socialnav_moe.train.rft.adapters`, generation and the before/after rewards in
:mod:`~socialnav_moe.train.rft.generate`, GRPO / GSPO in :mod:`~socialnav_moe.train.rft.grpo`
and DPO in :mod:`~socialnav_moe.train.rft.dpo`.
"""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

from socialnav_moe.config import parse_rft
from socialnav_moe.data.records import held_out_split, load_split
from socialnav_moe.proc import PhaseTimer, accelerator, is_main_process
from socialnav_moe.train.rft.adapters import RewardAdapter
from socialnav_moe.train.rft.base import METHODS, rft_prompts, select_prompts
from socialnav_moe.train.rft.dpo import build_dpo_pairs, train_dpo
from socialnav_moe.train.rft.generate import mean_rewards
from socialnav_moe.train.rft.grpo import grpo_trainer_class, train_grpo


def reward_spread_share(log: list[dict]) -> float | None:
    """The share of GRPO/GSPO groups whose rewards are not all equal (a group with no spread has
    advantage 0 everywhere, eq. 4, and teaches nothing): ``1 - mean`` of TRL's per-step
    ``frac_reward_zero_std``. None for DPO (no groups)."""
    zero = [e["frac_reward_zero_std"] for e in log if "frac_reward_zero_std" in e]
    return 1.0 - sum(zero) / len(zero) if zero else None


# ----------------------------------------------------------------------------- CLI
def main(args, ctx) -> int:
    from socialnav_moe.errors import InputError
    from socialnav_moe.io import atomic_path
    from socialnav_moe.model.weights import load
    from socialnav_moe.train import common

    # the timer also keeps the process CPU seconds of every phase
    job = common.start_job(args, ctx, "rft", timer=PhaseTimer())
    timer, seed, action_re = job.timer, job.seed, job.settings.action_regex
    reward_arg = getattr(args, "reward", None)
    try:  # the one check of a method and its reward (config.parse_rft)
        method, reward_name = parse_rft({"method": args.method, "reward": None if reward_arg in ("none", "") else reward_arg})
    except ValueError as err:
        raise InputError(ctx.config_file, str(err), record="--method/--reward") from None
    if method not in METHODS:
        raise InputError(ctx.config_file, f"--method must be one of {METHODS}, got {method!r}")
    settings, metrics = job.settings.rft, job.settings.metrics
    model, processor = load(args.init)
    model.to(accelerator())   # its own before-evaluation and DPO's sampling too, not only TRL's steps
    common.unfreeze(model)
    frozen = common.parse_bool(getattr(args, "vision_frozen", True))
    if frozen:  # before LoRA (the shared path attaches it): LoRA freezes the LM's own weights
        common.freeze(model.model.vision_tower)  # as in SFT: the tower stays as it was pretrained
    counts = common.trainable_counts(model)
    timer.mark("start")

    records = load_split(args.data, "train", action_re)
    images = Path(args.data) / "images"
    rows = select_prompts(rft_prompts(records, args.turns, images), settings.max_prompts, seed)
    # the reward before and after is measured on held-out prompts: the validation split's action
    # turns (a set without one: the test split's)
    held_out = load_split(args.data, held_out_split(args.data), action_re)
    eval_rows = select_prompts(rft_prompts(held_out, args.turns, images), settings.eval_prompts, seed)
    timer.mark("data")

    scorer_kw = {"ssr_model": metrics.ssr_model, "ssr_layers": metrics.ssr_layers}
    # the held-out evaluation's rewards; training gets its own adapter, so that no held-out text
    # enters its SSR cache (a cached embedding is the wrapped scorer's up to float noise, and
    # that noise would make the training depend on the held-out split)
    rewards = {name: RewardAdapter(name, **scorer_kw) for name in ("hard", "char", "ssr")}
    rewards["ssr"].score(["warm up"], ["warm up"])  # load the SSR scorer outside the timed phases
    reward = RewardAdapter(reward_name or "ssr", **scorer_kw)
    held_out = rewards[reward.name]
    if method == "dpo":  # import TRL's trainer here so that its import time counts as start-up
        from trl import DPOTrainer  # noqa: F401
    else:
        grpo_trainer_class()
    timer.mark("start")

    slug = method if reward_name is None else f"{method}-{reward_name}"
    params = {"recipe": args.recipe, "method": method, "reward": reward_name, "stage": dataclasses.asdict(settings),
              "metrics": dataclasses.asdict(metrics), "turns": args.turns, "vision_frozen": frozen, "seed": seed,
              "records": len(records), "prompts": len(rows), "threads": job.threads, **counts,
              "inputs": {"init": args.init, "data": args.data}}
    result = {"method": method, "reward": reward_name, "rft": slug, "turns": args.turns, "seed": seed,
              "vision_frozen": frozen, "prompts": len(rows), "eval_prompts": len(eval_rows),
              "settings": dataclasses.asdict(settings), "metrics": dataclasses.asdict(metrics),
              "recipe": args.recipe}
    key = reward.name

    def fit(ml, resume):
        """The held-out reward before, RFT itself, the held-out reward after (the shared path
        saves the model, OUT/model, and reports the timing)."""
        before = mean_rewards(model, processor, eval_rows, held_out, rewards, settings, seed + 1)
        timer.mark("eval_before")
        if method == "dpo":
            pairs, stats = build_dpo_pairs(
                model, processor, rows, [r["reference"] for r in rows], settings.grpo.num_generations,
                reward.kwargs["scorer"], temperature=settings.grpo.temperature,
                max_new_tokens=settings.grpo.max_completion_length, seed=seed)
            result["dpo_pairs"] = {k: stats[k] for k in ("built", "skipped", "samples")}
            ml.log_metrics({"dpo_pairs_built": stats["built"], "dpo_pairs_skipped": stats["skipped"]})
            out = train_dpo(model, processor, pairs, settings, seed, ml=ml, max_steps=args.max_steps,
                            resume=resume)
            clocks = stats["clocks"]
            out["times"] = {**{k: c.wall for k, c in clocks.items()}, **out["times"]}
            out["cpu"] = {**{k: c.cpu for k, c in clocks.items()}, **out["cpu"]}
        else:
            out = train_grpo(model, processor, rows, method, reward, settings, seed, ml=ml,
                             max_steps=args.max_steps, resume=resume)
        # the time since "eval_before": the measured parts, the rest is the trainer's set-up
        timer.split(out["times"], out["cpu"], "trainer_setup")
        after = mean_rewards(model, processor, eval_rows, held_out, rewards, settings, seed + 1)
        timer.mark("eval_after")
        result.update(steps=out["steps"], reward_before=before, reward_after=after, log=out["log"],
                      groups_with_reward_spread=reward_spread_share(out["log"]))
        ml.log_metrics({f"reward_before_greedy_{key}": before["greedy"][key],
                        f"reward_after_greedy_{key}": after["greedy"][key],
                        **({f"reward_before_sampled_{key}": before["sampled"][key],
                            f"reward_after_sampled_{key}": after["sampled"][key]} if "sampled" in before else {})})
        return out

    # OUT/model, then OUT/rft.json, each written atomically; OUT itself is not replaced, since
    # the MoE stage writes its folders (OUT/moe-e<E>k<K>/) beside them.
    out, times = job.fit_and_save(model, processor, settings, params, fit, recipe=args.recipe,
                                  out=Path(args.out) / "model", inputs=[args.init, args.data],
                                  max_steps=args.max_steps)
    before, after = result["reward_before"], result["reward_after"]
    result["seconds"] = timer.as_dict()
    result["cpu_seconds"] = timer.cpu_dict()
    if out["steps"]:
        result["seconds_per_step"] = {k: round(v / out["steps"], 3) for k, v in out["times"].items()}
        result["cpu_seconds_per_step"] = {k: round(v / out["steps"], 3) for k, v in out["cpu"].items()}
    if is_main_process():
        with atomic_path(Path(args.out) / "rft.json") as tmp:
            Path(tmp).write_text(json.dumps(result, indent=2, sort_keys=True) + "\n", encoding="utf-8")
    b, a = before["greedy"][key], after["greedy"][key]
    print(f"rft {slug}: {len(rows)} prompts, {out['steps']} steps; {len(eval_rows)} held-out prompts,"
          f" greedy {key} reward {b:.3f} -> {a:.3f}"
          + (f", sampled {before['sampled'][key]:.3f} -> {after['sampled'][key]:.3f}" if "sampled" in before else "")
          + f"; {times['total']:.0f}s wall, {result['cpu_seconds']['total']:.0f}s CPU -> {args.out}",
          file=sys.stderr)
    return 0

