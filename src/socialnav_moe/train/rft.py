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
  :func:`~socialnav_moe.train.rewards.normalize`) is skipped, and chosen never equals rejected.
  Then TRL's ``DPOTrainer`` (sigmoid loss, ``dpo_beta``; the paper gives no DPO
  hyper-parameters: we take DPO's own beta = 0.1 and RFT's learning rate and epochs).

Hyper-parameters: ``profiles.<p>.train.rft`` (paper profile: 3 epochs, lr 2e-6, G = 8, Sec.
IV-A; the rest, which the paper does not give, from the GRPO / GSPO papers: beta 0.04, clip
0.2 for token ratios and 3e-4 / 4e-4 for sequence ratios, temperature 1). The SSR scorer is
``profiles.<p>.metrics.ssr_model`` at layer ``ssr_layers``.

Output: ``OUT/model/`` (``model.load``), then ``OUT/rft.json``, each written atomically
(``OUT`` itself is not replaced: the MoE stage's ``OUT/moe-e<E>k<K>/`` folders live beside
them). ``rft.json``: method, reward, steps, the wall and CPU time split (start-up, data,
generation, reward, other rollout forwards, update, trainer set-up, the before/after
evaluation, save; also per step), the number of prompts, the DPO pairs built and skipped,
the per-step log, and the **mean reward before and after** on the training prompts: greedy answers scored by all
three rewards, and ``eval_samples`` sampled answers per prompt (training temperature, fixed
seed) scored by the run's reward (DPO: SSR). One MLflow run (rule ``rft``) with the settings
as parameters and, per step, TRL's logged metrics (reward mean and std, KL, clip fractions,
completion length, loss, ...).
"""

from __future__ import annotations

import copy
import json
import random
import sys
import time
from pathlib import Path
from typing import Callable, Sequence

from socialnav_moe import config

METHODS = ("dpo", "grpo", "gspo")
IMPORTANCE_LEVEL = {"grpo": "token", "gspo": "sequence"}
RFT_DEFAULTS = {"steps_per_generation": 1, "max_prompts": None, "eval_samples": 4,
                "eval_prompts": None, "dpo_batch_size": 4, "weight_decay": 0.0,
                "epsilon_grpo": 0.2, "epsilon_gspo": 3.0e-4, "epsilon_high_gspo": 4.0e-4,
                "temperature": 1.0, "beta": 0.04, "dpo_beta": 0.1, "num_generations": 8,
                "max_completion_length": 64}
METRIC_DEFAULTS = {"ssr_model": "minilm", "ssr_layers": 6}
# TRL's per-step log keys forwarded to MLflow (others, e.g. profiling, are left out).
LOGGED_KEYS = (
    "loss", "grad_norm", "learning_rate", "reward", "reward_std", "kl", "entropy",
    "frac_reward_zero_std", "completions/mean_length", "completions/min_length",
    "completions/max_length", "completions/clipped_ratio", "clip_ratio/low_mean",
    "clip_ratio/high_mean", "clip_ratio/region_mean", "step_time", "policy_loss",
    "rewards/chosen", "rewards/rejected", "rewards/accuracies", "rewards/margins",
    "logps/chosen", "logps/rejected", "mean_token_accuracy",
)


# ----------------------------------------------------------------------------- timing
class Stopwatch:
    """Accumulated wall and CPU seconds of a repeated phase (``with sw: ...``). CPU time is
    the process's (all threads): on a shared machine it shows the work apart from waiting."""

    def __init__(self):
        self.wall = self.cpu = 0.0
        self.count = 0

    def __enter__(self):
        self._t = (time.perf_counter(), time.process_time())
        return self

    def __exit__(self, *exc):
        self.wall += time.perf_counter() - self._t[0]
        self.cpu += time.process_time() - self._t[1]
        self.count += 1
        return False

    def reset(self):
        self.wall = self.cpu = 0.0
        self.count = 0


def _split(parts: dict[str, Stopwatch], total: Stopwatch, rest: str) -> tuple[dict, dict]:
    """``(wall, cpu)`` dicts of ``parts`` plus ``rest`` = ``total`` minus the parts."""
    wall = {k: v.wall for k, v in parts.items()}
    cpu = {k: v.cpu for k, v in parts.items()}
    wall[rest] = max(0.0, total.wall - sum(wall.values()))
    cpu[rest] = max(0.0, total.cpu - sum(cpu.values()))
    return wall, cpu


# ----------------------------------------------------------------------------- settings
def rft_settings(cfg: dict, profile: str) -> dict:
    """``profiles.<profile>.train.rft`` with :data:`RFT_DEFAULTS` filled in."""
    return {**RFT_DEFAULTS, **config.profile_settings(cfg, profile)["train"]["rft"]}


def metric_settings(cfg: dict, profile: str) -> dict:
    """``profiles.<profile>.metrics`` (the SSR scorer) with :data:`METRIC_DEFAULTS` filled in."""
    return {**METRIC_DEFAULTS, **(config.profile_settings(cfg, profile).get("metrics") or {})}


# ----------------------------------------------------------------------------- prompts
def rft_prompts(records: Sequence[dict], turns: str, images_dir: str | Path | None = None) -> list[dict]:
    """One RFT row per record: ``{"id", "prompt", "reference"[, "images"]}``.

    ``prompt`` is the chat up to and including the action question, string contents, no
    ``<image>`` (TRL inserts the image part before the first user text): the ground-truth
    earlier turns for ``turns="multi"``, the action question alone for ``"single"``.
    ``reference`` is the annotated action answer. With ``images_dir`` each row also carries
    ``images: [PIL image]`` (TRL's vision column).
    """
    from socialnav_moe.data import snei
    from socialnav_moe.evaluate.quick import action_prompt
    from socialnav_moe.train.common import load_image

    if turns not in ("multi", "single"):
        raise ValueError(f"turns must be 'multi' or 'single', got {turns!r}")
    rows = []
    for rec in records:
        row = {"id": rec.get("id"), "prompt": action_prompt(rec, turns),
               "reference": snei.action_turn(rec)[1]}
        if images_dir is not None:
            row["images"] = [load_image(images_dir, rec["image"])]
        rows.append(row)
    return rows


def select_prompts(rows: list[dict], max_prompts: int | None, seed: int = 0) -> list[dict]:
    """A fixed random subset of ``max_prompts`` rows (all rows when None), in file order.

    The subset depends on ``seed`` only (not on the method), so every RFT recipe of a seed sees
    the same prompts.
    """
    if max_prompts is None or max_prompts >= len(rows):
        return list(rows)
    keep = sorted(random.Random(int(seed)).sample(range(len(rows)), int(max_prompts)))
    return [rows[i] for i in keep]


def to_dataset(rows: list[dict], columns: Sequence[str] = ("prompt", "reference")):
    """A ``datasets.Dataset`` of ``columns`` plus the PIL ``images`` (stored as an Image feature)."""
    from datasets import Dataset

    if not rows:
        raise ValueError("no RFT prompts")
    data = {c: [r[c] for r in rows] for c in columns}
    if "images" in rows[0]:
        data["images"] = [r["images"] for r in rows]
    return Dataset.from_dict(data)


# ----------------------------------------------------------------------------- rewards
def completion_text(completion) -> str:
    """The text of one TRL completion: a string, or a conversational list of messages."""
    if isinstance(completion, str):
        return completion
    parts = []
    for message in completion:
        content = message.get("content", "") if isinstance(message, dict) else message
        if isinstance(content, list):
            content = "".join(p.get("text", "") for p in content if isinstance(p, dict))
        parts.append(str(content))
    return "".join(parts)


class CachedScorer:
    """A BERTScore scorer that embeds each distinct text once and keeps its token embeddings
    (LRU, ``max_texts``): a GRPO group repeats its reference G times, and the same answers
    recur across steps. Same numbers as the wrapped scorer (each text is encoded on its own
    attention mask, so its embedding does not depend on the batch it is in), up to float noise."""

    def __init__(self, scorer, max_texts: int = 8192):
        from collections import OrderedDict

        self.scorer, self.max_texts = scorer, int(max_texts)
        self.cache: "OrderedDict[str, tuple]" = OrderedDict()

    def embed(self, texts: list[str]) -> list[tuple]:
        missing = [t for t in dict.fromkeys(texts) if t not in self.cache]
        if missing:
            for t, e in zip(missing, self.scorer.embed(missing)):
                self.cache[t] = e
        out = []
        for t in texts:
            self.cache.move_to_end(t)
            out.append(self.cache[t])
        while len(self.cache) > self.max_texts:
            self.cache.popitem(last=False)
        return out

    def score(self, candidates: list[str], references: list[str]):
        from socialnav_moe.evaluate.bertscore import score_pairs

        return score_pairs(self.embed, candidates, references)


def cached_scorer(model: str = "minilm", num_layers: int = 6) -> CachedScorer:
    """The process-wide scorer of ``(model, num_layers)`` behind a :class:`CachedScorer`."""
    from socialnav_moe.evaluate.bertscore import get_scorer

    return CachedScorer(get_scorer(str(model), int(num_layers)))


class RewardAdapter:
    """TRL reward function ``(prompts, completions, reference, **kw) -> list[float]`` of one of
    :data:`socialnav_moe.train.rewards.REWARDS`; keeps the time spent and the number of calls."""

    def __init__(self, name: str, *, scorer=None, ssr_model: str = "minilm", ssr_layers: int = 6):
        from socialnav_moe.train.rewards import REWARDS

        if name not in REWARDS:
            raise ValueError(f"unknown reward {name!r}; expected one of {sorted(REWARDS)}")
        self.name, self.fn = name, REWARDS[name]
        if name == "ssr" and scorer is None:
            scorer = cached_scorer(ssr_model, ssr_layers)
        self.kwargs = {"scorer": scorer} if name == "ssr" else {}
        self.__name__ = f"{name}_reward"  # TRL names the logged metric rewards/<__name__>/mean
        self.clock = Stopwatch()

    @property
    def seconds(self) -> float:
        return self.clock.wall

    def score(self, responses: list[str], references: list[str]) -> list[float]:
        with self.clock:
            return [float(r) for r in self.fn(list(responses), list(references), **self.kwargs)]

    def __call__(self, prompts=None, completions=None, reference=None, **kwargs) -> list[float]:
        if reference is None:
            raise ValueError("the RFT dataset needs a 'reference' column (the annotated action answer)")
        return self.score([completion_text(c) for c in completions], list(reference))


# ----------------------------------------------------------------------------- GRPO / GSPO
def _device_kwargs() -> dict:
    import torch

    cuda = torch.cuda.is_available()
    return {"bf16": bool(cuda and torch.cuda.is_bf16_supported()), "fp16": False, "use_cpu": not cuda}


def _common_kwargs(settings: dict, seed: int, output_dir, max_steps: int | None) -> dict:
    kw = dict(output_dir=str(output_dir), num_train_epochs=float(settings["epochs"]),
              learning_rate=float(settings["lr"]), gradient_accumulation_steps=1,
              weight_decay=float(settings.get("weight_decay") or 0.0), lr_scheduler_type="constant",
              optim="adamw_torch", max_grad_norm=1.0, logging_strategy="steps", logging_steps=1,
              logging_first_step=True, save_strategy="no", eval_strategy="no", report_to=[],
              disable_tqdm=True, seed=int(seed), data_seed=int(seed), dataloader_num_workers=0,
              dataloader_pin_memory=False, push_to_hub=False, remove_unused_columns=False,
              **_device_kwargs())
    if max_steps is not None:
        kw["max_steps"] = int(max_steps)
    return kw


def grpo_config(method: str, settings: dict, *, seed: int = 0, output_dir: str | Path = "rft-trainer",
                max_steps: int | None = None):
    """``trl.GRPOConfig`` of GRPO (token-level ratio) or GSPO (sequence-level ratio, eq. 3).

    ``settings`` is a ``train.rft`` block: ``batch_size`` completions per optimiser step (a
    multiple of ``num_generations``), ``steps_per_generation`` optimiser steps per rollout
    batch, ``beta`` (KL, eq. 2/5; must be > 0), ``epsilon_grpo`` or ``epsilon_gspo`` /
    ``epsilon_high_gspo`` (clip), ``temperature``, ``max_completion_length``, ``lr``, ``epochs``.
    """
    from trl import GRPOConfig

    if method not in IMPORTANCE_LEVEL:
        raise ValueError(f"GRPO-style method must be 'grpo' or 'gspo', got {method!r}")
    settings = {**RFT_DEFAULTS, **settings}
    beta = float(settings["beta"])
    if beta <= 0:
        raise ValueError(f"rft.beta must be > 0 (the KL term of eq. 2), got {beta}")
    g, bs = int(settings["num_generations"]), int(settings["batch_size"])
    if bs % g:
        raise ValueError(f"rft.batch_size {bs} must be a multiple of num_generations {g}")
    if method == "gspo":
        eps, eps_high = float(settings["epsilon_gspo"]), float(settings["epsilon_high_gspo"])
    else:
        eps = eps_high = float(settings["epsilon_grpo"])
    return GRPOConfig(
        **_common_kwargs(settings, seed, output_dir, max_steps),
        per_device_train_batch_size=bs, steps_per_generation=int(settings["steps_per_generation"]),
        num_generations=g, num_iterations=1, max_completion_length=int(settings["max_completion_length"]),
        temperature=float(settings["temperature"]), top_p=1.0, top_k=0,
        beta=beta, epsilon=eps, epsilon_high=eps_high,
        importance_sampling_level=IMPORTANCE_LEVEL[method], loss_type="grpo",
        scale_rewards="group", disable_dropout=True, shuffle_dataset=True,
        mask_truncated_completions=False, log_completions=False, pad_to_multiple_of=None,
    )


_GRPO = None


def grpo_trainer_class():
    """``GRPOTrainer`` that (1) takes the reference model as an argument (a frozen copy of the
    SFT policy: TRL would rebuild it with ``from_pretrained``, which does not know our model
    layout, e.g. Phi's LM-head bias) and (2) times generation and the whole rollout."""
    global _GRPO
    if _GRPO is None:
        from trl import GRPOTrainer
        from trl.trainer.utils import add_fused_lm_head, disable_dropout_in_model

        class RFTGRPOTrainer(GRPOTrainer):
            def __init__(self, *a, ref_model=None, args=None, **kw):
                beta = float(args.beta)
                args.beta = 0.0  # no reference model built by TRL ...
                try:
                    super().__init__(*a, args=args, **kw)
                finally:
                    args.beta = beta
                self.beta = beta  # ... ours instead
                if beta != 0.0:
                    if ref_model is None:
                        raise ValueError("beta > 0 needs a reference model")
                    ref_model.eval()
                    for p in ref_model.parameters():
                        p.requires_grad_(False)
                    if args.disable_dropout:
                        disable_dropout_in_model(ref_model)
                    add_fused_lm_head(ref_model, temperature=self.temperature,
                                      cast_lm_head_to_fp32=args.cast_lm_head_to_fp32)
                    self.ref_model = self.accelerator.prepare_model(ref_model, evaluation_mode=True)
                self.clocks = {"generation": Stopwatch(), "rollout": Stopwatch()}

            def _generate(self, prompts):
                with self.clocks["generation"]:
                    return super()._generate(prompts)

            def _generate_and_score_completions(self, inputs):
                with self.clocks["rollout"]:
                    return super()._generate_and_score_completions(inputs)

        _GRPO = RFTGRPOTrainer
    return _GRPO


def train_grpo(model, processor, rows: list[dict], method: str, reward: RewardAdapter, settings: dict,
               seed: int, *, ml=None, max_steps: int | None = None) -> dict:
    """GRPO / GSPO on ``rows`` in place; returns ``{"steps", "log", "times", "cpu"}``: the wall
    and CPU seconds of generation (sampling the groups), reward, the other rollout forwards
    (reference and old-policy log-probabilities) and the update (forward + backward + step)."""
    import shutil
    import tempfile

    from transformers import PrinterCallback, set_seed

    from socialnav_moe.train.common import metric_logger

    ref = copy.deepcopy(model)
    dataset = to_dataset(rows)
    set_seed(int(seed))
    work = tempfile.mkdtemp(prefix="socialnav-rft-")
    try:
        args = grpo_config(method, settings, seed=seed, output_dir=work, max_steps=max_steps)
        logger = _logger(metric_logger(ml))
        trainer = grpo_trainer_class()(model=model, reward_funcs=[reward], args=args,
                                       train_dataset=dataset, processing_class=processor,
                                       callbacks=[logger], ref_model=ref)
        trainer.remove_callback(PrinterCallback)
        reward.clock.reset()
        total = Stopwatch()
        with total:
            trainer.train()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    model.eval()
    gen, rollout = trainer.clocks["generation"], trainer.clocks["rollout"]
    wall, cpu = _split({"generation": gen, "reward": reward.clock}, rollout, "rollout_forwards")
    up_wall, up_cpu = _split({"rollout": rollout}, total, "update")
    wall["update"], cpu["update"] = up_wall["update"], up_cpu["update"]
    return {"steps": int(trainer.state.global_step), "log": logger.history, "times": wall, "cpu": cpu}


def _logger(base):
    """``common.metric_logger`` forwarding the RFT keys, also keeping every log dict."""
    base.KEYS = LOGGED_KEYS
    base.history = []
    on_log = base.on_log

    def on_log_all(args, state, control, logs=None, **kwargs):
        if logs:
            base.history.append({"step": int(state.global_step),
                                 **{k: v for k, v in logs.items() if isinstance(v, (int, float))}})
        return on_log(args, state, control, logs=logs, **kwargs)

    base.on_log = on_log_all
    return base


# ----------------------------------------------------------------------------- generation
def _structured(messages: list[dict], image) -> list[dict]:
    from socialnav_moe.evaluate.quick import _with_image

    return _with_image(messages, image)


def generate(model, processor, rows: list[dict], *, n: int = 1, do_sample: bool = False,
             temperature: float = 1.0, max_new_tokens: int = 64, batch_size: int = 32,
             seed: int = 0) -> list[list[str]]:
    """``n`` answers per row (greedy when ``do_sample`` is False), batched with left padding.

    Sampling is seeded (``torch.manual_seed(seed)`` once, then the batches in order), so the
    same model, rows and seed give the same answers.
    """
    import torch

    tok = processor.tokenizer
    per_batch = max(1, batch_size // max(1, n))
    out: list[list[str]] = []
    old_side = tok.padding_side
    if do_sample:
        torch.manual_seed(int(seed))
    was_training = model.training
    model.eval()
    try:
        tok.padding_side = "left"
        for i in range(0, len(rows), per_batch):
            chunk = rows[i:i + per_batch]
            batch = [_structured(r["prompt"], r["images"][0]) for r in chunk]
            inputs = processor.apply_chat_template(
                batch, add_generation_prompt=True, tokenize=True, return_dict=True,
                return_tensors="pt", processor_kwargs={"padding": True, "padding_side": "left"})
            inputs = {k: v.to(model.device) for k, v in inputs.items()}
            kw = dict(do_sample=True, temperature=float(temperature), top_p=1.0, top_k=0) if do_sample \
                else dict(do_sample=False)
            with torch.no_grad():
                ids = model.generate(**inputs, max_new_tokens=int(max_new_tokens), num_return_sequences=n,
                                     pad_token_id=tok.pad_token_id, eos_token_id=tok.eos_token_id, **kw)
            texts = [t.strip() for t in tok.batch_decode(ids[:, inputs["input_ids"].shape[1]:],
                                                         skip_special_tokens=True)]
            out += [texts[j * n:(j + 1) * n] for j in range(len(chunk))]
    finally:
        tok.padding_side = old_side
        model.train(was_training)
    return out


def mean_rewards(model, processor, rows: list[dict], reward: RewardAdapter, others: dict, settings: dict,
                 seed: int) -> dict:
    """Mean rewards of the model on ``rows``: greedy answers under every reward in ``others``
    (name -> RewardAdapter, the run's included), and ``eval_samples`` sampled answers per row
    (the training temperature, seed ``seed``) under the run's reward."""
    refs = [r["reference"] for r in rows]
    max_new = int(settings["max_completion_length"])
    greedy = [a[0] for a in generate(model, processor, rows, max_new_tokens=max_new)]
    result = {"greedy": {name: _mean(fn.score(greedy, refs)) for name, fn in others.items()}}
    k = int(settings.get("eval_samples") or 0)
    if k > 0:
        sampled = generate(model, processor, rows, n=k, do_sample=True,
                           temperature=float(settings["temperature"]), max_new_tokens=max_new, seed=seed)
        flat = [a for group in sampled for a in group]
        result["sampled"] = {reward.name: _mean(reward.score(flat, [g for g in refs for _ in range(k)]))}
        result["sampled_n"] = k
    result["examples"] = [{"reference": r, "greedy": g} for r, g in list(zip(refs, greedy))[:3]]
    return result


def _mean(xs: list[float]) -> float:
    return float(sum(xs) / len(xs)) if xs else float("nan")


# ----------------------------------------------------------------------------- DPO
def build_dpo_pairs(model, processor, prompts: list[dict], references: list[str], group_size: int,
                    scorer, *, temperature: float = 1.0, max_new_tokens: int = 64, seed: int = 0,
                    sampler: Callable[[list[dict], int], list[list[str]]] | None = None) -> tuple[list[dict], dict]:
    """DPO pairs from ``group_size`` samples of the SFT policy per prompt.

    chosen = the annotated answer; rejected = the sample with the lowest SSR (``scorer``: a
    BERTScore scorer, or any ``(responses, references) -> list[float]``) against it, among the
    samples that differ from the answer after :func:`~socialnav_moe.train.rewards.normalize`
    (ties: the first). A prompt whose samples all equal the answer is skipped. ``sampler(rows,
    n) -> n texts per row`` replaces the model's sampling (tests). Returns ``(pairs, stats)``;
    each pair is the prompt row plus ``chosen``/``rejected`` (conversational) and ``ssr``;
    ``stats`` holds ``built``, ``skipped``, ``samples`` and the seconds spent sampling and scoring.
    """
    from socialnav_moe.train.rewards import normalize, ssr_reward

    if len(prompts) != len(references):
        raise ValueError(f"{len(prompts)} prompts but {len(references)} references")
    sampling, scoring = Stopwatch(), Stopwatch()
    with sampling:
        if sampler is None:
            samples = generate(model, processor, prompts, n=group_size, do_sample=True,
                               temperature=temperature, max_new_tokens=max_new_tokens, seed=seed)
        else:
            samples = sampler(prompts, group_size)
    plain = scorer if callable(scorer) and not hasattr(scorer, "score") else \
        (lambda ys, gs: ssr_reward(ys, gs, scorer=scorer))

    def score(ys, gs):
        with scoring:
            return plain(ys, gs)
    pairs, skipped = [], 0
    for row, ref, group in zip(prompts, references, samples):
        if len(group) != group_size:
            raise ValueError(f"sampler gave {len(group)} answers, expected {group_size}")
        wrong = [y for y in group if normalize(y) != normalize(ref)]
        if not wrong:
            skipped += 1
            continue
        ssr = [float(s) for s in score(wrong, [ref] * len(wrong))]
        worst = min(range(len(wrong)), key=lambda i: ssr[i])
        pair = {k: v for k, v in row.items() if k not in ("reference",)}
        pair.update(chosen=[{"role": "assistant", "content": ref}],
                    rejected=[{"role": "assistant", "content": wrong[worst]}], ssr=ssr[worst])
        pairs.append(pair)
    stats = {"built": len(pairs), "skipped": skipped, "samples": group_size * len(prompts),
             "clocks": {"generation": sampling, "reward": scoring}}
    print(f"rft dpo: {len(pairs)} pairs built from {len(prompts)} prompts, {skipped} skipped "
          f"(all {group_size} samples equal the annotated answer)", file=sys.stderr)
    return pairs, stats


def dpo_config(settings: dict, *, seed: int = 0, output_dir: str | Path = "dpo-trainer",
               max_steps: int | None = None):
    """``trl.DPOConfig``: sigmoid loss, ``beta = dpo_beta``, RFT's lr and epochs."""
    from trl import DPOConfig

    settings = {**RFT_DEFAULTS, **settings}
    return DPOConfig(**_common_kwargs(settings, seed, output_dir, max_steps),
                     per_device_train_batch_size=int(settings["dpo_batch_size"]),
                     beta=float(settings["dpo_beta"]), loss_type=["sigmoid"], max_length=None,
                     precompute_ref_log_probs=False, disable_dropout=True)


def train_dpo(model, processor, pairs: list[dict], settings: dict, seed: int, *, ml=None,
              max_steps: int | None = None) -> dict:
    """DPO on ``pairs`` in place (reference: a frozen copy of the SFT policy)."""
    import shutil
    import tempfile

    from transformers import PrinterCallback, set_seed
    from trl import DPOTrainer

    from socialnav_moe.train.common import metric_logger

    if not pairs:
        return {"steps": 0, "log": [], "times": {"update": 0.0}, "cpu": {"update": 0.0}}
    ref = copy.deepcopy(model).eval()
    dataset = to_dataset(pairs, columns=("prompt", "chosen", "rejected"))
    set_seed(int(seed))
    work = tempfile.mkdtemp(prefix="socialnav-dpo-")
    try:
        args = dpo_config(settings, seed=seed, output_dir=work, max_steps=max_steps)
        logger = _logger(metric_logger(ml))
        trainer = DPOTrainer(model=model, ref_model=ref, args=args, train_dataset=dataset,
                             processing_class=processor, callbacks=[logger])
        trainer.remove_callback(PrinterCallback)
        total = Stopwatch()
        with total:
            trainer.train()
    finally:
        shutil.rmtree(work, ignore_errors=True)
    model.eval()
    return {"steps": int(trainer.state.global_step), "log": logger.history,
            "times": {"update": total.wall}, "cpu": {"update": total.cpu}}


# ----------------------------------------------------------------------------- CLI
def _timer():
    """``common.Timer`` that also keeps the process CPU seconds of every phase."""
    from socialnav_moe.train.common import Timer

    class PhaseTimer(Timer):
        def __init__(self):
            super().__init__()
            self.cpu_last, self.cpu = 0.0, {}  # process CPU time is 0 when the process starts

        def mark(self, phase: str) -> float:
            now = time.process_time()
            self.cpu[phase] = self.cpu.get(phase, 0.0) + now - self.cpu_last
            self.cpu_last = now
            return super().mark(phase)

        def split(self, wall: dict, cpu: dict, rest: str) -> None:
            """Charge the time since the last mark to the measured parts and the rest to ``rest``."""
            now, now_cpu = time.time(), time.process_time()
            dt, dc = max(0.0, now - self.last), now_cpu - self.cpu_last
            self.last, self.cpu_last = now, now_cpu
            for k in wall:
                self.phases[k] = self.phases.get(k, 0.0) + wall[k]
                self.cpu[k] = self.cpu.get(k, 0.0) + cpu.get(k, 0.0)
            self.phases[rest] = self.phases.get(rest, 0.0) + max(0.0, dt - sum(wall.values()))
            self.cpu[rest] = self.cpu.get(rest, 0.0) + max(0.0, dc - sum(cpu.values()))

        def cpu_dict(self) -> dict:
            out = {k: round(v, 2) for k, v in self.cpu.items()}
            out["total"] = round(time.process_time(), 2)
            return out

    return PhaseTimer()


def main(args) -> int:
    timer = _timer()
    from socialnav_moe import tracking
    from socialnav_moe.errors import InputError
    from socialnav_moe.io import atomic_path
    from socialnav_moe.model import load, save
    from socialnav_moe.train import common

    threads = common.set_threads()
    common.quiet()
    cfg = config.load(args.config)
    profile = args.profile or cfg["profile"]
    method, reward_name = args.method, getattr(args, "reward", None)
    if reward_name in ("none", ""):
        reward_name = None
    if method not in METHODS:
        raise InputError(args.config, f"--method must be one of {METHODS}, got {method!r}")
    if method == "dpo" and reward_name is not None:
        raise InputError(args.config, f"--method dpo takes no --reward (got {reward_name!r})")
    if method != "dpo" and reward_name is None:
        raise InputError(args.config, f"--method {method} needs --reward hard|char|ssr")
    settings = rft_settings(cfg, profile)
    metrics = metric_settings(cfg, profile)
    seed = int(args.seed)
    model, processor = load(args.init)
    common.unfreeze(model)
    frozen = common.parse_bool(getattr(args, "vision_frozen", True))
    if frozen:
        common.freeze(model.model.vision_tower)  # as in SFT: the tower stays as it was pretrained
    counts = common.trainable_counts(model)
    timer.mark("start")

    records = common.load_split(args.data, "train", cfg)
    rows = select_prompts(rft_prompts(records, args.turns, Path(args.data) / "images"),
                          settings["max_prompts"], seed)
    eval_rows = rows if settings.get("eval_prompts") is None else rows[:int(settings["eval_prompts"])]
    timer.mark("data")

    scorer_kw = {"ssr_model": str(metrics["ssr_model"]), "ssr_layers": int(metrics["ssr_layers"])}
    rewards = {name: RewardAdapter(name, **scorer_kw) for name in ("hard", "char", "ssr")}
    rewards["ssr"].score(["warm up"], ["warm up"])  # load the SSR scorer outside the timed phases
    reward = rewards[reward_name or "ssr"]
    if method == "dpo":  # import TRL's trainer here so that its import time counts as start-up
        from trl import DPOTrainer  # noqa: F401
    else:
        grpo_trainer_class()
    timer.mark("start")

    slug = method if reward_name is None else f"{method}-{reward_name}"
    params = {"recipe": args.recipe, "method": method, "reward": reward_name, "stage": settings,
              "metrics": metrics, "turns": args.turns, "vision_frozen": frozen, "seed": seed,
              "records": len(records), "prompts": len(rows), "threads": threads, **counts,
              "inputs": {"init": args.init, "data": args.data}}
    result = {"method": method, "reward": reward_name, "rft": slug, "turns": args.turns, "seed": seed,
              "vision_frozen": frozen, "prompts": len(rows), "eval_prompts": len(eval_rows),
              "settings": settings, "metrics": metrics, "recipe": args.recipe}
    with tracking.run("rft", profile, params=params, recipe=args.recipe, seed=seed) as ml:
        timer.mark("start")
        before = mean_rewards(model, processor, eval_rows, reward, rewards, settings, seed + 1)
        timer.mark("eval_before")
        if method == "dpo":
            pairs, stats = build_dpo_pairs(
                model, processor, rows, [r["reference"] for r in rows], int(settings["num_generations"]),
                rewards["ssr"].kwargs["scorer"], temperature=float(settings["temperature"]),
                max_new_tokens=int(settings["max_completion_length"]), seed=seed)
            result["dpo_pairs"] = {k: stats[k] for k in ("built", "skipped", "samples")}
            ml.log_metrics({"dpo_pairs_built": stats["built"], "dpo_pairs_skipped": stats["skipped"]})
            out = train_dpo(model, processor, pairs, settings, seed, ml=ml, max_steps=args.max_steps)
            clocks = stats["clocks"]
            out["times"] = {**{k: c.wall for k, c in clocks.items()}, **out["times"]}
            out["cpu"] = {**{k: c.cpu for k, c in clocks.items()}, **out["cpu"]}
        else:
            out = train_grpo(model, processor, rows, method, reward, settings, seed, ml=ml,
                             max_steps=args.max_steps)
        # the time since "eval_before": the measured parts, the rest is the trainer's set-up
        timer.split(out["times"], out["cpu"], "trainer_setup")
        after = mean_rewards(model, processor, eval_rows, reward, rewards, settings, seed + 1)
        timer.mark("eval_after")
        result.update(steps=out["steps"], reward_before=before, reward_after=after, log=out["log"])
        key = reward.name
        ml.log_metrics({f"reward_before_greedy_{key}": before["greedy"][key],
                        f"reward_after_greedy_{key}": after["greedy"][key],
                        **({f"reward_before_sampled_{key}": before["sampled"][key],
                            f"reward_after_sampled_{key}": after["sampled"][key]} if "sampled" in before else {})})
        # OUT/model and then OUT/rft.json, each written atomically; OUT itself is not replaced,
        # since the MoE stage writes its folders (OUT/moe-e<E>k<K>/) beside them.
        save(model, processor, Path(args.out) / "model")
        timer.mark("save")
        result["seconds"] = timer.as_dict()
        result["cpu_seconds"] = timer.cpu_dict()
        if out["steps"]:
            result["seconds_per_step"] = {k: round(v / out["steps"], 3) for k, v in out["times"].items()}
            result["cpu_seconds_per_step"] = {k: round(v / out["steps"], 3) for k, v in out["cpu"].items()}
        with atomic_path(Path(args.out) / "rft.json") as tmp:
            Path(tmp).write_text(json.dumps(result, indent=2, sort_keys=True) + "\n", encoding="utf-8")
        times = timer.report("rft", ml)
    b, a = before["greedy"][key], after["greedy"][key]
    print(f"rft {slug}: {len(rows)} prompts, {out['steps']} steps, greedy {key} reward {b:.3f} -> {a:.3f}"
          + (f", sampled {before['sampled'][key]:.3f} -> {after['sampled'][key]:.3f}" if "sampled" in before else "")
          + f"; {times['total']:.0f}s wall, {result['cpu_seconds']['total']:.0f}s CPU -> {args.out}",
          file=sys.stderr)
    return 0


def add_arguments(p) -> None:
    """The ``rft`` subcommand's arguments (the same lines as in ``cli.py``)."""
    p.add_argument("--config", default="config.yaml", help="config file (default: config.yaml)")
    p.add_argument("--profile", default=None, help="profile (default: the config's `profile`)")
    p.add_argument("--init", required=True, help="model folder to start from (SFT output)")
    p.add_argument("--data", required=True, help="dataset folder (train.jsonl, images/)")
    p.add_argument("--turns", default="multi", choices=["multi", "single"],
                   help="multi: image + ground-truth dialogue up to the action question; "
                        "single: the action question alone")
    p.add_argument("--method", required=True, choices=["dpo", "grpo", "gspo"])
    p.add_argument("--reward", default=None, choices=["hard", "char", "ssr", "none"],
                   help="GRPO/GSPO reward: hard (eq. 6), char (eq. 7), ssr (eq. 10); none for dpo")
    p.add_argument("--vision-frozen", default="true", choices=["true", "false"],
                   help="true: keep the vision tower frozen (default); false: train it too")
    p.add_argument("--seed", type=int, required=True, help="random seed")
    p.add_argument("--out", required=True, help="output folder: model/ and rft.json")
    p.add_argument("--recipe", default=None, help="recipe slug (MLflow tag)")
    p.add_argument("--max-steps", type=int, default=None,
                   help="stop after this many optimiser steps (tests, profiling)")


if __name__ == "__main__":  # python -m socialnav_moe.train.rft ... (same as python -m socialnav_moe rft)
    import argparse

    from socialnav_moe.errors import InputError

    parser = argparse.ArgumentParser(prog="socialnav_moe.train.rft", description=__doc__.splitlines()[0])
    add_arguments(parser)
    try:
        sys.exit(main(parser.parse_args()))
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
