"""benchmarks/roofline_bench.py: the share of the matmul throughput at their shapes the stages
reach; the FLOP count of a product against a hand count, and of a recorded step against
torch's own FLOP counter."""

import collections
import json
from pathlib import Path

import pytest
from conftest import benchmark_module

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    with benchmark_module("roofline_bench") as mod:
        yield mod


def test_flops_of_one_product_by_hand(bench):
    assert bench.flops("aten::mm", ((3, 4), (4, 5))) == 2 * 3 * 4 * 5
    assert bench.flops("aten::addmm", ((5,), (3, 4), (4, 5))) == 2 * 3 * 4 * 5
    assert bench.flops("aten::bmm", ((2, 3, 4), (2, 4, 5))) == 2 * 2 * 3 * 4 * 5


def test_recorded_products_count_what_torchs_flop_counter_counts(bench):
    import torch
    from torch.utils.flop_counter import FlopCounterMode

    lin, x, y = torch.nn.Linear(8, 16), torch.randn(5, 8), torch.randn(2, 5, 8)

    def work():
        lin(x).sum().backward()
        torch.bmm(y, y.transpose(1, 2))

    calls = bench.matmul_shapes(work)
    with FlopCounterMode(display=False) as counter:
        work()
    assert sum(bench.flops(op, s) * n for (op, s), n in calls.items()) == counter.get_total_flops()
    assert isinstance(calls, collections.Counter) and bench.replay_seconds(calls, 1) > 0


@pytest.mark.skipif(not __import__("os").environ.get("SLOW_CHECKS"),
                    reason="a timing bench end to end (under a minute); .ci/run sets SLOW_CHECKS=1")
def test_the_bench_on_the_smoke_model(bench, stage_env, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    from socialnav_moe.model.moe import upcycle
    from socialnav_moe.model.weights import load, save

    moe, processor = load(stage_env["align"])
    upcycle(moe, experts=2, top_k=1, seed=0)
    save(moe, processor, tmp_path / "moe")
    out = tmp_path / "roofline.json"
    monkeypatch.setattr("sys.argv", ["roofline_bench.py", "--profile", "smoke", "--repeats", "1", "--batch", "4",
                                     "--eval-batch", "4", "--model", str(stage_env["align"]),
                                     "--moe-model", str(tmp_path / "moe"),
                                     "--data", str(stage_env["data"]), "--out", str(out)])
    assert bench.main() == 0
    res = json.loads(out.read_text())
    for work in ("sft_step", "moeft_step", "eval_dialogues"):
        r = res[work]
        assert r["matmul_gflops"] > 0 and 0 < r["share"] == pytest.approx(r["matmul_alone_s"] / r["work_s"], abs=2e-3)
