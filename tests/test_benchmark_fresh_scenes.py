"""benchmarks/fresh_scenes.py: models evaluated on test scenes after the DAG's."""

import json
from pathlib import Path

import pytest
import yaml
from conftest import CONFIG, benchmark_module

from socialnav_moe.errors import InputError


@pytest.fixture(scope="module")
def fs():
    with benchmark_module("fresh_scenes") as mod:
        yield mod


def _write(path: Path, recs: list[dict]) -> None:
    path.write_text("".join(json.dumps(r) + "\n" for r in recs))


def test_split_fresh_keeps_the_scenes_after_the_dags_and_refuses_a_different_start(fs, tmp_path):
    recs = [{"id": f"test-000{i}", "x": i} for i in range(5)]
    _write(tmp_path / "test.jsonl", recs)
    _write(tmp_path / "dag.jsonl", recs[:3])
    assert fs.split_fresh(tmp_path, tmp_path / "dag.jsonl") == 2
    assert [json.loads(line)["id"] for line in (tmp_path / "fresh.jsonl").read_text().splitlines()] == [
        "test-0003", "test-0004"]
    _write(tmp_path / "dag.jsonl", [recs[0], {"id": "test-0001", "x": 9}])
    with pytest.raises(InputError, match=r"dag.jsonl:2: differs from the regenerated"):
        fs.split_fresh(tmp_path, tmp_path / "dag.jsonl")
    _write(tmp_path / "dag.jsonl", recs)
    with pytest.raises(InputError, match="no scenes after the DAG's 5"):
        fs.split_fresh(tmp_path, tmp_path / "dag.jsonl")


def test_raised_config_changes_only_n_test(fs, tmp_path):
    out = fs.raised_config(Path(CONFIG), "smoke", 99, tmp_path / "c.yaml")
    before, after = yaml.safe_load(Path(CONFIG).read_text()), yaml.safe_load(out.read_text())
    assert after["profiles"]["smoke"]["data"]["n_test"] == 99
    after["profiles"]["smoke"]["data"]["n_test"] = before["profiles"]["smoke"]["data"]["n_test"]
    assert after == before


def test_means_group_the_seeds_of_one_recipe(fs):
    runs = {"r/a/seed0/sft/model": {"fresh": 0.5, "dag_test": 0.6}, "r/a/seed1/sft/model": {"fresh": 0.7, "dag_test": None},
            "r/b/seed0/model": {"fresh": 0.1, "dag_test": 0.2}}
    got = fs.means(runs)
    assert got["r/a/seed*/sft/model"] == {"seeds": 2, "fresh": pytest.approx(0.6), "dag_test": 0.6}
    assert got["r/b/seed*/model"] == {"seeds": 1, "fresh": 0.1, "dag_test": 0.2}


def test_end_to_end_on_a_smoke_model(fs, stage_env, tmp_path):
    """The regenerated split starts with the smoke data's own test scenes (scene i depends on
    (seed, i) only); the model is evaluated on the new ones."""
    dag_n = len((stage_env["data"] / "test.jsonl").read_text().splitlines())
    res = fs.main(["--models", str(stage_env["align"]), "--dag-data", str(stage_env["data"]),
                   "--config", CONFIG, "--profile", "smoke", "--n", "3", "--work", str(tmp_path / "w"),
                   "--out", str(tmp_path / "o.json")])
    assert res["dag_test_scenes"] == dag_n and res["fresh_scenes"] == 3
    run = res["runs"][str(stage_env["align"])]
    assert run["n"] == 3 and 0.0 <= run["fresh"] <= 1.0
    ids = [json.loads(line)["id"] for line in (tmp_path / "w/data/fresh.jsonl").read_text().splitlines()]
    assert ids == [f"test-{i:04d}" for i in range(dag_n, dag_n + 3)]
    assert json.loads((tmp_path / "o.json").read_text())["fresh_scenes"] == 3
