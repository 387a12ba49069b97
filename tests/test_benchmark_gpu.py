"""benchmarks/gpu_bench.py: its CPU check (a few-layer model of the paper's families) writes the
FPS JSON; without a CUDA GPU the default run measures nothing and says so."""

import json

import pytest
from conftest import benchmark_module


@pytest.fixture(scope="module")
def bench():
    with benchmark_module("gpu_bench") as mod:
        yield mod


def test_the_cpu_check_writes_the_fps_json(bench, tmp_path):
    out = tmp_path / "gpu.json"
    assert bench.main(["--device", "cpu", "--tiny", "--skip-smoke", "--skip-chain", "--turns", "2", "--warmup", "1",
                       "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    turn = res["action_turn"]
    assert res["model"]["recipe"].startswith("phi-siglip/") and res["model"]["params"] > 0
    assert turn["fps"] == pytest.approx(1 / turn["seconds_mean"], rel=0.01) and turn["turns"] == 2
    assert turn["context_tokens"] == bench.CONTEXT_TOKENS + turn["image_tokens"]


def test_without_cuda_the_default_run_measures_nothing(bench, tmp_path, capsys):
    import torch

    if torch.cuda.is_available():
        pytest.skip("a CUDA GPU is here")
    assert bench.main(["--out", str(tmp_path / "gpu.json")]) == 1
    assert "no CUDA GPU" in capsys.readouterr().err and not (tmp_path / "gpu.json").exists()
