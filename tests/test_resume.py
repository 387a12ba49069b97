"""Checkpoint and resume of a training stage (issue 15 item 1, issue 16 item 1): an SFT stopped
after a checkpoint continues from it and ends with the weights of a run that never stopped; a
checkpoint folder left by another configuration is never resumed; checkpointing itself changes
nothing; the folder is gone once the model is saved. (The SIGKILL of a real SFT job under
Snakemake: ``tests/test_interrupt.py``.)"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import yaml

torch = pytest.importorskip("torch")
pytest.importorskip("trl")

from conftest import CONFIG, Stop, stop_after_step  # noqa: E402

from socialnav_moe import cli  # noqa: E402
from socialnav_moe.model.weights import CheckpointError, read_state_dict  # noqa: E402
from socialnav_moe.train import common  # noqa: E402
from socialnav_moe.train.checkpoints import FINGERPRINT, Resume, resume_dir  # noqa: E402

STEPS = 9          # optimiser steps of each SFT run (6 an epoch); a checkpoint every 3: steps 3, 6, 9


@pytest.fixture(scope="module")
def env(stage_env, tmp_path_factory):
    root = tmp_path_factory.mktemp("resume")
    cfg = yaml.safe_load(Path(CONFIG).read_text())
    cfg["profiles"]["smoke"]["train"]["sft"]["checkpoint_steps"] = 3
    config = root / "config.yaml"
    config.write_text(yaml.safe_dump(cfg))
    return {**stage_env, "root": root, "config": config}


def sft(env, out, config=None, lr=None):
    config = config or env["config"]
    if lr is not None:
        cfg = yaml.safe_load(Path(config).read_text())
        cfg["profiles"]["smoke"]["train"]["sft"]["lr"] = lr
        config = Path(out).parent / f"{Path(out).name}.yaml"
        config.write_text(yaml.safe_dump(cfg))
    code = cli.main([str(a) for a in ("sft", "--config", config, "--profile", "smoke",
                                      "--init", env["align"], "--data", env["data"], "--turns",
                                      "multi", "--vision-frozen", "true", "--seed", 0, "--out", out,
                                      "--max-steps", STEPS, "--recipe", "test")])
    assert code == 0
    return read_state_dict(out)


def same(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


@pytest.fixture(scope="module")
def uninterrupted(env):
    out = env["root"] / "whole"
    weights = sft(env, out)
    assert not resume_dir(out).exists(), "the checkpoint folder outlived the saved model"
    return weights


def test_checkpointing_changes_nothing(env, uninterrupted):
    plain = sft(env, env["root"] / "plain", config=CONFIG)
    assert same(plain, uninterrupted)


@pytest.mark.parametrize("stop, checkpoint", [(5, 3), (8, 6)])  # within epoch 0; epoch 1
def test_a_stopped_sft_resumes_to_the_uninterrupted_weights(env, uninterrupted, monkeypatch, capsys,
                                                             stop, checkpoint):
    out = env["root"] / f"stopped{stop}"
    stop_after_step(monkeypatch, common, stop)
    with pytest.raises(Stop):
        sft(env, out)
    monkeypatch.undo()
    assert not out.exists()
    folder = resume_dir(out)
    assert sorted(p.name for p in folder.glob("checkpoint-*")) == [f"checkpoint-{checkpoint}"]
    assert (folder / FINGERPRINT).is_file()
    capsys.readouterr()
    resumed = sft(env, out)
    assert f"resuming from {folder / f'checkpoint-{checkpoint}'}" in capsys.readouterr().err
    assert same(resumed, uninterrupted)
    assert not folder.exists()


def test_a_checkpoint_of_another_configuration_is_not_resumed(env, uninterrupted, monkeypatch, capsys):
    out = env["root"] / "other"
    stop_after_step(monkeypatch, common, 4)
    with pytest.raises(Stop):
        sft(env, out, lr=1.0e-2)
    monkeypatch.undo()
    assert (resume_dir(out) / "checkpoint-3").is_dir()
    capsys.readouterr()
    weights = sft(env, out)             # the configured lr: a fresh start
    assert "resuming" not in capsys.readouterr().err
    assert same(weights, uninterrupted)


def test_a_checkpoint_cut_short_is_skipped_and_one_with_wrong_tensors_refused(env, tmp_path):
    resume = Resume.prepare(tmp_path / "model", {"a": 1}, [])
    (resume.folder / "checkpoint-9").mkdir()            # killed while writing: no trainer state
    (resume.folder / "checkpoint-2").mkdir()
    (resume.folder / "checkpoint-2" / "trainer_state.json").write_text("{}")
    assert resume.checkpoint() == resume.folder / "checkpoint-2"
    assert Resume.prepare(tmp_path / "model", {"a": 1}, []).checkpoint() is not None
    assert Resume.prepare(tmp_path / "model", {"a": 2}, []).checkpoint() is None  # emptied

    from socialnav_moe.model.weights import load
    from socialnav_moe.train.checkpoints import StrictCheckpointMixin

    model, _ = load(env["align"])
    state = {k: v for k, v in model.state_dict().items() if "lm_head" not in k and "embed" not in k}
    bad = tmp_path / "bad"
    bad.mkdir()
    from safetensors.torch import save_file

    save_file({k: v.contiguous() for k, v in list(state.items())[:-1]}, str(bad / "model.safetensors"))

    class Fake(StrictCheckpointMixin):
        class accelerator:
            @staticmethod
            def unwrap_model(m, keep_torch_compile=False):
                return m

    fake = Fake()
    fake.model = model
    with pytest.raises(CheckpointError, match="missing keys"):
        fake._load_from_checkpoint(str(bad))
    assert os.listdir(bad) == ["model.safetensors"]
