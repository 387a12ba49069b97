"""benchmarks/heldout_slices.py: accuracy on the test scenes chosen on and on the unseen ones."""

import json
import math

import pytest
from conftest import benchmark_module

from socialnav_moe.errors import InputError


@pytest.fixture(scope="module")
def ts():
    with benchmark_module("heldout_slices") as mod:
        yield mod


def test_slices_split_by_scene_index_not_by_position(ts):
    ids = ["test-0003", "test-0250", "test-0001", "test-0300", "test-0400"]
    got = ts.slices(ids, [1, 0, 0, 1, 1], split=200)
    assert got["chosen_on"] == {"n": 2, "accuracy": 0.5}
    assert got["unseen"]["n"] == 3 and got["unseen"]["accuracy"] == pytest.approx(2 / 3)
    d = got["difference"]
    half = 1.96 * math.sqrt(0.25 / 2 + (2 / 3) * (1 / 3) / 3)
    assert d["value"] == pytest.approx(1 / 6) and d["ci95"] == pytest.approx([1 / 6 - half, 1 / 6 + half])


def test_a_scene_without_a_full_reference_action_is_left_out(ts):
    got = ts.slices(["test-0000", "test-0001", "test-0300"], [1, None, 0], split=200)
    assert got["chosen_on"] == {"n": 1, "accuracy": 1.0} and got["unseen"] == {"n": 1, "accuracy": 0.0}


def test_an_all_chosen_run_has_no_difference(ts):
    got = ts.slices(["test-0000", "test-0001"], [1, 1], split=200)
    assert got["unseen"] == {"n": 0, "accuracy": None} and "difference" not in got


def test_main_reads_metrics_and_means_over_runs(ts, tmp_path):
    paths = []
    for s, acts in enumerate(([1, 1, 0, 0], [1, 0, 0, 0])):
        p = tmp_path / f"m{s}.json"
        p.write_text(json.dumps({"per_record": {"id": ["test-0000", "test-0001", "test-0002", "test-0003"],
                                                "action": acts}}))
        paths.append(str(p))
    res = ts.main([*paths, "--split", "2", "--out", str(tmp_path / "o.json")])
    assert res["mean"] == {"chosen_on": 0.75, "unseen": 0.0}
    assert json.loads((tmp_path / "o.json").read_text())["split"] == 2


def test_a_file_without_per_record_is_one_clear_error(ts, tmp_path):
    p = tmp_path / "bad.json"
    p.write_text(json.dumps({"action_accuracy": 0.5}))
    with pytest.raises(InputError, match="per_record"):
        ts.main([str(p), "--out", str(tmp_path / "o.json")])
    with pytest.raises(ValueError, match="not a test-scene id"):
        ts.scene_index("train-0001")


def test_mix_expected_weights_the_chosen_slices_accuracy_per_action_by_the_unseen_mix(ts):
    ids = ["test-0000", "test-0001", "test-0002", "test-0003", "test-0200", "test-0201", "test-0202"]
    labels = dict(zip(ids, ["a", "a", "b", "b", "b", "b", "c"]))
    correct = [1, 1, 0, 1, 0, 0, 1]
    # chosen: a 1.0, b 0.5, overall 0.75; unseen actions b, b, c (c unseen in chosen -> 0.75)
    assert ts.mix_expected(ids, correct, labels, split=200) == pytest.approx((0.5 + 0.5 + 0.75) / 3)
    assert ts.mix_expected(ids[:4], correct[:4], labels, split=200) is None


def test_main_with_data_reports_mix_expected_and_refuses_an_unknown_scene(ts, tmp_path):
    data = tmp_path / "test.jsonl"
    acts = [("stop", "slow"), ("move forward", "fast"), ("stop", "slow"), ("move forward", "fast")]
    data.write_text("".join(json.dumps({"id": f"test-000{i}", "meta": {"action": {"direction": d, "speed": s}}})
                            + "\n" for i, (d, s) in enumerate(acts)))
    m = tmp_path / "m.json"
    m.write_text(json.dumps({"per_record": {"id": [f"test-000{i}" for i in range(4)], "action": [1, 0, 0, 0]}}))
    res = ts.main([str(m), "--split", "2", "--data", str(data), "--out", str(tmp_path / "o.json")])
    # chosen: stop 1.0, forward 0.0; the unseen slice holds one of each -> 0.5
    assert res["runs"][str(m)]["unseen"]["mix_expected"] == 0.5 and res["mean"]["unseen_mix_expected"] == 0.5
    m.write_text(json.dumps({"per_record": {"id": ["test-0000", "test-0009"], "action": [1, 0]}}))
    with pytest.raises(InputError, match="test-0009"):
        ts.main([str(m), "--data", str(data), "--out", str(tmp_path / "o.json")])
    data.write_text(json.dumps({"id": "test-0000", "meta": {}}) + "\n")
    with pytest.raises(InputError, match=r"test.jsonl:1: no id or meta.action"):
        ts.main([str(m), "--data", str(data), "--out", str(tmp_path / "o.json")])
