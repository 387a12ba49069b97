"""benchmarks/attention_bench.py: the three ways of a language-model step agree in their loss."""

import json
from pathlib import Path

from conftest import benchmark_module

ROOT = Path(__file__).resolve().parents[1]


def test_three_ways_time_the_same_losses(stage_env, tmp_path, monkeypatch):
    monkeypatch.chdir(ROOT)
    out = tmp_path / "attention.json"
    with benchmark_module("attention_bench") as bench:
        assert bench.main(["--profile", "smoke", "--corpus", str(stage_env["pretrain"]),
                           "--tokenizer", str(stage_env["root"] / "tok"), "--batch", "4",
                           "--steps", "3", "--out", str(out)]) == 0
    res = json.loads(out.read_text())
    assert set(res["seconds_per_step"]) == set(bench.WAYS)
    assert all(v > 0 for v in res["seconds_per_step"].values())
    assert res["steps_timed"] == 1 and 0 < res["padding_share"] < 1
    assert res["max_loss_difference"] < 1e-4  # the fused GELU and the unpadded attention agree
