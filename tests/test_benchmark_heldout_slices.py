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
