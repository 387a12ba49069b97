"""Eqs. 2-5 by hand against the loss TRL's GRPOTrainer computes with our ``grpo_config``.

For fixed per-token log-probabilities of the policy, the old policy and the reference policy,
and fixed rewards of one group, the GRPO (token-level ratio) and GSPO (sequence-level ratio,
eq. 3) losses are computed here from the equations alone, in plain Python, and compared with
``GRPOTrainer._compute_loss`` run on the same tensors (its model forward replaced by the fixed
log-probabilities). The old policy differs from the current one, so the clip of eq. 2 and an
importance weight on the KL term (TRL's ``use_bias_correction_kl``) would both show.

Reading of the equations, as GRPO (DeepSeekMath) and TRL do: the objective is maximised, so
the loss is its negative; eq. 5's k3 is taken per token and averaged over the response's
tokens; each response's terms are averaged over its tokens, then over the group (1/G of eq. 2).
Eq. 4's std is the sample standard deviation of the group's rewards (TRL adds 1e-4).
"""

import dataclasses
import math
import statistics
from collections import defaultdict
from pathlib import Path
from types import SimpleNamespace

import pytest

torch = pytest.importorskip("torch")
trl = pytest.importorskip("trl")

from socialnav_moe import config  # noqa: E402
from socialnav_moe.settings import profile_settings  # noqa: E402
from socialnav_moe.train.rft.grpo import grpo_config  # noqa: E402

CONFIG = str(Path(__file__).resolve().parents[1] / "config.yaml")

# One group of G = 4 responses, 3 tokens each (the last response has 2: its third is padding).
LOGP = [[-0.9, -1.2, -0.3], [-2.0, -0.4, -0.7], [-0.5, -0.6, -1.5], [-1.1, -0.8, 0.0]]
OLD = [[-1.0, -1.0, -0.5], [-1.8, -0.5, -0.9], [-0.7, -0.6, -1.2], [-1.0, -1.0, 0.0]]
REF = [[-1.1, -0.9, -0.4], [-1.9, -0.6, -0.8], [-0.6, -0.7, -1.4], [-1.2, -0.9, 0.0]]
MASK = [[1, 1, 1], [1, 1, 1], [1, 1, 1], [1, 1, 0]]
REWARDS = [1.0, 0.0, 0.25, 0.5]


def advantages(rewards):
    """Eq. 4: (R_i - mean) / std over the group."""
    mean, std = statistics.fmean(rewards), statistics.stdev(rewards)
    return [(r - mean) / (std + 1e-4) for r in rewards]


def k3(ref_logp, logp):
    """Eq. 5 per token: pi_ref/pi_theta - log(pi_ref/pi_theta) - 1."""
    d = ref_logp - logp
    return math.exp(d) - d - 1


def clipped(ratio, adv, eps_low, eps_high):
    """The min(., clip(.)) term of eq. 2."""
    return min(ratio * adv, min(max(ratio, 1 - eps_low), 1 + eps_high) * adv)


def hand_loss(level, beta, eps_low, eps_high):
    """-J of eq. 2 with the ratio of eq. 3 (sequence) or per token (token-level GRPO)."""
    total = 0.0
    for logp, old, ref, mask, adv in zip(LOGP, OLD, REF, MASK, advantages(REWARDS)):
        tokens = [t for t, m in enumerate(mask) if m]
        kl = [k3(ref[t], logp[t]) for t in tokens]
        if level == "sequence":
            # eq. 3: (pi/pi_old)^(1/|y|) = exp(mean over tokens of the log-ratio)
            s = math.exp(statistics.fmean(logp[t] - old[t] for t in tokens))
            terms = [-clipped(s, adv, eps_low, eps_high) + beta * k for k in kl]
        else:
            terms = [-clipped(math.exp(logp[t] - old[t]), adv, eps_low, eps_high) + beta * k
                     for t, k in zip(tokens, kl)]
        total += statistics.fmean(terms)
    return total / len(LOGP)


def trl_loss(args):
    """``GRPOTrainer._compute_loss`` on the fixed tensors, with ``args`` (a GRPOConfig)."""
    from trl import GRPOTrainer

    logp = torch.tensor(LOGP, requires_grad=True)
    accelerator = SimpleNamespace(reduce=lambda t, reduction="sum": t, gather=lambda t: t,
                                  gather_for_metrics=lambda t: t, sync_gradients=True)
    fake = SimpleNamespace(
        args=args, beta=args.beta, loss_type=args.loss_type, epsilon_low=args.epsilon,
        epsilon_high=args.epsilon_high, importance_sampling_level=args.importance_sampling_level,
        top_entropy_quantile=1.0, use_vllm=False, off_policy_mask_threshold=None,
        aux_loss_enabled=False, _entropy_bonus_enabled=False, current_gradient_accumulation_steps=1,
        model=SimpleNamespace(training=True), accelerator=accelerator,
        _metrics=defaultdict(lambda: defaultdict(list)),
        _get_per_token_logps_and_entropies=lambda *a, **k: (logp, torch.zeros_like(logp), None))
    n = len(LOGP)
    inputs = {"prompt_ids": torch.zeros(n, 1, dtype=torch.long), "prompt_mask": torch.ones(n, 1),
              "completion_ids": torch.zeros(n, 3, dtype=torch.long), "completion_mask": torch.tensor(MASK),
              "advantages": torch.tensor(advantages(REWARDS)), "old_per_token_logps": torch.tensor(OLD),
              "ref_per_token_logps": torch.tensor(REF)}
    return float(GRPOTrainer._compute_loss(fake, None, inputs).detach())


@pytest.mark.parametrize("method", ["grpo", "gspo"])
def test_trl_loss_with_our_config_is_eqs_2_to_5(method, tmp_path):
    cfg = config.load(CONFIG)
    # a larger clip than the paper profile's so that some ratios of the fixed numbers fall inside
    rft = profile_settings(cfg, "paper").rft
    settings = dataclasses.replace(rft, grpo=dataclasses.replace(rft.grpo, epsilon_gspo=0.02, epsilon_grpo=0.2))
    args = grpo_config(method, settings, output_dir=tmp_path)
    eps = args.epsilon
    assert args.epsilon_high == eps                                    # eq. 2: symmetric clip
    expected = hand_loss(args.importance_sampling_level, args.beta, eps, eps)
    assert trl_loss(args) == pytest.approx(expected, rel=1e-5, abs=1e-7)


def test_the_bias_corrected_kl_is_not_eq_5(tmp_path):
    """The check can fail: TRL's default importance-weighted k3 gives another loss."""
    cfg = config.load(CONFIG)
    rft = profile_settings(cfg, "paper").rft
    settings = dataclasses.replace(rft, grpo=dataclasses.replace(rft.grpo, beta=0.5, kl_bias_correction=True))
    args = grpo_config("gspo", settings, output_dir=tmp_path)
    expected = hand_loss("sequence", args.beta, args.epsilon, args.epsilon)
    assert trl_loss(args) != pytest.approx(expected, rel=1e-3)
