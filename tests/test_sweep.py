"""``sweep``: a setting's values each run through a stage and scored on the validation split."""

import json
from pathlib import Path

import pytest

from socialnav_moe import cli
from socialnav_moe.analysis import sweep as S
from socialnav_moe.errors import InputError

CONFIG = str(Path(__file__).resolve().parents[1] / "config.yaml")


def test_a_setting_and_its_values_read_as_yaml():
    assert S.parse_setting("profiles.tiny.train.moeft.epochs=2,3") == (
        ["profiles", "tiny", "train", "moeft", "epochs"], [2, 3])
    assert S.parse_setting("a.b=true,0.5,x")[1] == [True, 0.5, "x"]
    with pytest.raises(InputError, match="KEY=VALUE"):
        S.parse_setting("a.b")


def test_with_setting_changes_one_leaf_of_a_copy():
    cfg = {"p": {"t": {"lr": 1, "epochs": 2}}}
    out = S.with_setting(cfg, ["p", "t", "lr"], 5)
    assert out == {"p": {"t": {"lr": 5, "epochs": 2}}} and cfg["p"]["t"]["lr"] == 1
    with pytest.raises(InputError, match="no section p.x"):
        S.with_setting(cfg, ["p", "x", "lr"], 5)


def test_best_is_the_highest_action_accuracy_then_sms():
    means = {"a": {"action_accuracy": 0.5, "sms": 0.9}, "b": {"action_accuracy": 0.6, "sms": 0.1},
             "c": {"action_accuracy": 0.6, "sms": 0.2}}
    assert S.best(means) == "c"


def test_an_unknown_section_is_one_error_line(tmp_path, capsys):
    code = cli.main(["sweep", "--config", CONFIG, "--profile", "smoke", "--set", "profiles.smoke.nosuch.lr=1",
                     "--eval-data", str(tmp_path), "--out", str(tmp_path / "s"), "--", "sft"])
    assert code == 2 and capsys.readouterr().err.strip().endswith("no section profiles.smoke.nosuch in the config")


@pytest.mark.slow
def test_two_values_of_the_sft_learning_rate_on_the_validation_split(stage_env, tmp_path):
    out = tmp_path / "sweep"
    code = cli.main(["sweep", "--config", CONFIG, "--profile", "smoke",
                     "--set", "profiles.smoke.train.sft.lr=0.002,0.000001", "--eval-data", str(stage_env["data"]),
                     "--out", str(out), "--", "sft", "--init", str(stage_env["align"]),
                     "--data", str(stage_env["data"]), "--max-steps", "2"])
    assert code == 0
    doc = json.loads((out / "sweep.json").read_text())
    assert [r["value"] for r in doc["runs"]] == [0.002, 0.000001] and doc["split"] == "val"
    assert all(r["n"] == 4 for r in doc["runs"])  # the smoke profile's 4 validation scenes
    assert doc["best"] in ("0.002", "1e-06")
    assert "lr: 1.0e-06" in (out / "1e-06" / "config.yaml").read_text()
    predictions = (out / "1e-06" / "seed0" / "val" / "predictions.jsonl").read_text().splitlines()
    val_ids = {json.loads(line)["id"] for line in (stage_env["data"] / "val.jsonl").read_text().splitlines()}
    assert {json.loads(line)["id"] for line in predictions} == val_ids
