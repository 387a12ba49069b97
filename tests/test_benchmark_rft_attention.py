"""benchmarks/rft_attention_bench.py: the RFT stage with and without the CPU's unpadded attention."""

import json

import pytest
from conftest import CONFIG, benchmark_module


@pytest.fixture(scope="module")
def rb():
    with benchmark_module("rft_attention_bench", helpers=("dag_bench",)) as mod:
        yield mod


def test_parse_timing_reads_the_last_timing_line(rb):
    err = "step 1/2\ntiming rft: start 1.0s, update 2.5s\nnoise\ntiming rft: start 3.0s, rollout_forwards 4.25s\n"
    assert rb.parse_timing(err) == {"start": 3.0, "rollout_forwards": 4.25}
    with pytest.raises(ValueError, match="no 'timing rft:' line"):
        rb.parse_timing("step 1/2\n")


def test_medians_per_way_and_part(rb):
    runs = [{"way": "unpadded", "timing": {"update": 1.0}}, {"way": "sdpa", "timing": {"update": 5.0}},
            {"way": "unpadded", "timing": {"update": 3.0}}, {"way": "unpadded", "timing": {"update": 2.0}}]
    assert rb.medians(runs) == {"unpadded": {"update": 2.0}, "sdpa": {"update": 5.0}}


def test_the_sdpa_way_switches_the_unpadded_attention_off(rb, monkeypatch):
    from socialnav_moe import cli
    from socialnav_moe.model import attention

    seen = []

    def fake_base(model, enabled=True):
        seen.append(enabled)

    monkeypatch.setattr(attention, "unpadded_attention", fake_base)
    monkeypatch.setattr(cli, "main", lambda args: attention.unpadded_attention("model") or 0)
    assert rb.child("unpadded", []) == 0 and rb.child("sdpa", []) == 0
    assert seen == [True, False]


@pytest.mark.skipif(not __import__("os").environ.get("SLOW_CHECKS"),
                    reason="a timing bench end to end (under a minute); .ci/run sets SLOW_CHECKS=1")
def test_end_to_end_on_a_smoke_model(rb, stage_env, tmp_path):
    out = tmp_path / "o.json"
    res = rb.main(["--init", str(stage_env["align"]), "--data", str(stage_env["data"]), "--config", CONFIG,
                   "--profile", "smoke", "--steps", "1", "--rounds", "1", "--out", str(out)])
    assert [r["way"] for r in res["runs"]] == ["unpadded", "sdpa"] and all(r["steps"] == 1 for r in res["runs"])
    assert {"update", "rollout_forwards", "generation"} <= set(res["median"]["sdpa"])
    assert json.loads(out.read_text())["median"] == res["median"]
