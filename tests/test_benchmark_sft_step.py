"""benchmarks/sft_step_bench.py --breakdown: the SFT stage's step split by part."""

import json
from pathlib import Path

import pytest
from conftest import benchmark_module

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def bench():
    with benchmark_module("sft_step_bench") as mod:
        yield mod


def _run_bench(bench, stage_env, tmp_path, monkeypatch, *args) -> dict:
    """The bench's ``main`` on the smoke Step I model (one timed repeat); its JSON."""
    monkeypatch.chdir(ROOT)
    out = tmp_path / "bench.json"
    monkeypatch.setattr("sys.argv", ["sft_step_bench.py", "--profile", "smoke", "--repeats", "1", *args,
                                     "--model", str(stage_env["align"]), "--data", str(stage_env["data"]),
                                     "--out", str(out)])
    bench.main()
    return json.loads(out.read_text())


class Owner:
    def f(self, x):
        return x + 1


def test_clock_times_each_call_and_restores_the_function(bench):
    clock = bench.Clock()
    original = Owner.f
    clock.wrap(Owner, "f", "f")
    assert Owner().f(1) == 2 and Owner().f(2) == 3
    assert clock.calls == {"f": 2} and clock.seconds["f"] >= 0
    clock.restore()
    assert Owner.f is original


def test_breakdown_parts_add_up_to_the_step(bench, stage_env, tmp_path, monkeypatch):
    import accelerate
    import torch

    backward = accelerate.Accelerator.backward
    res = _run_bench(bench, stage_env, tmp_path, monkeypatch, "--breakdown", "2")
    parts = res["parts_seconds_per_step"]
    assert set(parts) == {"collate", "loss_forward", "backward", "clip_grad_norm", "optimizer_step", "rest"}
    assert abs(sum(parts.values()) - res["seconds_per_step"]) < 1e-3
    assert res["calls"]["loss_forward"] == res["calls"]["optimizer_step"] == res["calls"]["backward"] == 2
    assert res["calls"]["collate"] >= 2 and res["isolated_step_seconds"]["plain"] > 0
    # nothing stays wrapped or hooked after the run
    assert accelerate.Accelerator.backward is backward
    opt = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=0.1)
    opt.step()


def test_the_step_paths_are_timed(bench, stage_env, tmp_path, monkeypatch):
    res = _run_bench(bench, stage_env, tmp_path, monkeypatch, "--batch", "2")
    assert res["batch"] == 2 and set(res["seconds_per_step"]) == {"plain", "trl_fused"}
    assert all(v > 0 for v in res["seconds_per_step"].values())
