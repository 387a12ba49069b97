"""Has MoE fine-tuning changed the model? The experts' weight divergence and the routing entropy,
each against an independent computation (numpy / the definition)."""

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from socialnav_moe.evaluate import score as S  # noqa: E402
from socialnav_moe.model.moe import MoEBlock, expert_divergence, routing_entropy  # noqa: E402


def _block(experts=3):
    torch.manual_seed(0)
    mlp = torch.nn.Sequential(torch.nn.Linear(4, 8), torch.nn.GELU(), torch.nn.Linear(8, 4))
    return MoEBlock(mlp, hidden_size=4, num_experts=experts, top_k=1)


def test_freshly_upcycled_experts_do_not_diverge():
    assert expert_divergence(_block()) == 0.0
    assert expert_divergence(_block(experts=1)) is None


def test_divergence_is_the_mean_relative_distance_of_expert_pairs():
    block = _block()
    with torch.no_grad():
        for i, e in enumerate(block.experts):
            for p in e.parameters():
                p.add_(0.1 * (i + 1) * torch.randn_like(p))
    flat = [np.concatenate([p.detach().numpy().ravel() for p in e.parameters()]) for e in block.experts]
    want = np.mean([np.linalg.norm(a - b) / ((np.linalg.norm(a) + np.linalg.norm(b)) / 2)
                    for i, a in enumerate(flat) for b in flat[i + 1:]])
    assert expert_divergence(block) == pytest.approx(float(want), rel=1e-5)


def test_routing_entropy():
    assert routing_entropy([7, 0, 0]) == 0.0
    assert routing_entropy([5, 5]) == pytest.approx(math.log(2))
    assert routing_entropy([1, 1, 2]) == pytest.approx(-(2 * 0.25 * math.log(0.25) + 0.5 * math.log(0.5)))


def test_metrics_json_carries_divergence_and_entropy_per_layer():
    system = {"moe": {"expert_divergence": [0.2, 0.4]}}
    rows = [{"routing_layers": [[3, 1], [4, 0]], "system": system},
            {"routing_layers": [[1, 3], [4, 0]], "system": system}]
    m = S.moe_metrics(rows)
    assert m["expert_divergence"] == pytest.approx(0.3)
    assert m["moe"]["routing_entropy"] == pytest.approx([math.log(2), 0.0])   # layer 0: 4/4, layer 1: 8/0
    assert m["routing_entropy"] == pytest.approx(math.log(2) / 2)
    dense = S.moe_metrics([{"system": {"moe": {"expert_divergence": []}}}])
    assert dense == {"expert_divergence": None, "routing_entropy": None, "moe": None}
