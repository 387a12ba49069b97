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
def test_a_value_of_the_sft_learning_rate_on_the_validation_split(stage_env, tmp_path):
    """One value end to end (the ranking of several is tested above, the chain below)."""
    out = tmp_path / "sweep"
    code = cli.main(["sweep", "--config", CONFIG, "--profile", "smoke",
                     "--set", "profiles.smoke.train.sft.lr=0.000001", "--eval-data", str(stage_env["data"]),
                     "--out", str(out), "--", "sft", "--init", str(stage_env["align"]),
                     "--data", str(stage_env["data"]), "--max-steps", "2"])
    assert code == 0
    doc = json.loads((out / "sweep.json").read_text())
    assert [r["value"] for r in doc["runs"]] == [0.000001] and doc["split"] == "val" and doc["best"] == "1e-06"
    assert doc["runs"][0]["n"] == 4  # the smoke profile's 4 validation scenes
    assert "lr: 1.0e-06" in (out / "1e-06" / "config.yaml").read_text()
    predictions = (out / "1e-06" / "seed0" / "val" / "predictions.jsonl").read_text().splitlines()
    val_ids = {json.loads(line)["id"] for line in (stage_env["data"] / "val.jsonl").read_text().splitlines()}
    assert {json.loads(line)["id"] for line in predictions} == val_ids

def test_a_chain_splits_on_double_colons():
    assert S.split_chain(["align", "--slm", "phi", "::", "sft", "--data", "d"]) == [
        ["align", "--slm", "phi"], ["sft", "--data", "d"]]
    assert S.split_chain(["sft"]) == [["sft"]]
    with pytest.raises(InputError, match="empty stage"):
        S.split_chain(["align", "::"])


def test_probe_lm_values_rank_by_action_then_direction():
    means = {"1": {"action_accuracy": 0.5, "direction_accuracy": 0.7},
             "2": {"action_accuracy": 0.5, "direction_accuracy": 0.8}}
    assert S.best(means, "probe-lm") == "2"


def test_a_chain_gives_each_later_stage_the_model_before_it(tmp_path, monkeypatch):
    """The commands a two-stage sweep runs, with every stage faked: the second stage gets the
    first's model as --init, and probe-lm scores the last one on the validation split."""
    calls = []

    def fake_run(cmd, log):
        calls.append(cmd[3:])
        out = Path(cmd[cmd.index("--out") + 1])
        if cmd[3] == "probe-lm":
            out.write_text(json.dumps({"action_accuracy": 0.5, "direction_accuracy": 0.6,
                                       "speed_accuracy": 0.7, "n": 4}))
        else:
            out.mkdir(parents=True)
            (out / "config.json").write_text("{}")

    monkeypatch.setattr(S, "_run", fake_run)
    code = cli.main(["sweep", "--config", CONFIG, "--profile", "smoke", "--set",
                     "profiles.smoke.train.pretrain_lm.epochs=1", "--score", "probe-lm", "--tokenizer", "tok",
                     "--eval-data", "data", "--out", str(tmp_path / "s"), "--", "pretrain-lm", "--slm", "phi",
                     "::", "sft", "--data", "d{seed}"])
    assert code == 0
    first, second, probe = calls
    assert first[0] == "pretrain-lm" and second[:4] == ["sft", "--data", "d0", "--init"]
    assert second[4] == str(tmp_path / "s" / "1" / "seed0" / "run")
    assert probe[probe.index("--lm") + 1] == str(tmp_path / "s" / "1" / "seed0" / "run2")
    assert probe[probe.index("--split") + 1] == "val"
    doc = json.loads((tmp_path / "s" / "sweep.json").read_text())
    assert doc["score"] == "probe-lm" and doc["means"]["1"]["direction_accuracy"] == 0.6
