"""LoRA for SFT and RFT (issue 15 item 1): adapters only on the language model's named layers,
the LM's own weights frozen, the merge equal to W + (alpha / r) B A computed by hand, and the
saved model a plain one (no adapter tensor) that the next stage loads strictly."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest
import yaml

torch = pytest.importorskip("torch")
pytest.importorskip("peft")

from conftest import CONFIG  # noqa: E402

from socialnav_moe import cli  # noqa: E402
from socialnav_moe.context import load_context  # noqa: E402
from socialnav_moe.model.weights import load, read_state_dict  # noqa: E402
from socialnav_moe.train import lora  # noqa: E402
from socialnav_moe.training_settings import LoraSettings  # noqa: E402

LORA = {"r": 4, "alpha": 8.0, "targets": ["q_proj", "v_proj"]}


def _config(tmp_path, stage: str, **extra) -> Path:
    cfg = yaml.safe_load(Path(CONFIG).read_text())
    cfg["profiles"]["smoke"]["train"][stage].update(lora=LORA, **extra)
    path = tmp_path / f"{stage}.yaml"
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_adapters_sit_on_the_language_models_named_layers_only(stage_env):
    model, _ = load(stage_env["align"])
    n = lora.attach(model, LoraSettings(**LORA), seed=0)
    names = [name for name, _ in lora._lora_layers(model)]
    assert n == len(names) == 2 * model.config.text_config.num_hidden_layers
    assert all(name.startswith("model.language_model.") and name.endswith(("q_proj", "v_proj"))
               for name in names)
    trainable = {k for k, p in model.named_parameters() if p.requires_grad}
    assert trainable and all("lora_" in k or not k.startswith("model.language_model.") for k in trainable)
    assert any(k.startswith("model.multi_modal_projector.") for k in trainable)  # still trains
    with pytest.raises(ValueError, match="match no linear layer"):
        lora.attach(load(stage_env["align"])[0], LoraSettings(r=2, alpha=2, targets=("nope",)), 0)


def test_merge_is_w_plus_scaled_b_a_and_keeps_the_function(stage_env):
    model, processor = load(stage_env["align"])
    lora.attach(model, LoraSettings(**LORA), seed=0)
    name, layer = lora._lora_layers(model)[0]
    with torch.no_grad():
        for _, m in lora._lora_layers(model):       # non-zero B: the adapters change the layer
            m.lora_B["default"].weight.normal_(0, 0.1)
    w = layer.get_base_layer().weight.detach().clone()
    a, b = layer.lora_A["default"].weight.detach(), layer.lora_B["default"].weight.detach()
    ids = torch.tensor([[1, 5, 9, 13, 2]])
    with torch.no_grad():
        before = model.model.language_model(input_ids=ids).last_hidden_state
    assert lora.merge(model) == 2 * model.config.text_config.num_hidden_layers
    merged = model.get_submodule(name)
    assert isinstance(merged, torch.nn.Linear)
    assert torch.allclose(merged.weight, w + (LORA["alpha"] / LORA["r"]) * b @ a, atol=1e-6)
    with torch.no_grad():
        after = model.model.language_model(input_ids=ids).last_hidden_state
    assert torch.allclose(before, after, atol=1e-5)
    assert not [k for k in model.state_dict() if "lora_" in k]


def test_sft_with_lora_saves_a_plain_model(stage_env, tmp_path):
    out = tmp_path / "sft"
    assert cli.main([str(a) for a in ("sft", "--config", _config(tmp_path, "sft"), "--profile", "smoke",
                                      "--init", stage_env["align"], "--data", stage_env["data"],
                                      "--turns", "multi", "--vision-frozen", "true", "--seed", 0,
                                      "--out", out, "--max-steps", 3, "--recipe", "test")]) == 0
    saved, init = read_state_dict(out), read_state_dict(stage_env["align"])
    assert saved.keys() == init.keys()                 # no adapter tensor, the usual layout
    load(out)                                          # strict load
    changed = {k for k in saved if not torch.equal(saved[k], init[k])}
    lm = {k for k in changed if k.startswith("model.language_model.")}
    assert lm and all(k.endswith(("q_proj.weight", "v_proj.weight")) for k in lm)  # merged adapters
    assert any(k.startswith("model.multi_modal_projector.") for k in changed)
    assert not any(".vision_tower." in k for k in changed)


def test_rft_with_lora_and_a_resumed_checkpoint(stage_env, tmp_path, monkeypatch):
    """GSPO with LoRA, stopped after step 3 of 4 (checkpoints every 2, a rollout batch serving 2
    steps), resumed: the same weights as the run that never stopped, and a plain saved model."""
    from conftest import Stop, stop_after_step

    from socialnav_moe.train.rft import grpo
    from socialnav_moe.train.rft.stage import main

    config = _config(tmp_path, "rft", checkpoint_steps=2, max_prompts=4, eval_samples=1,
                     max_completion_length=12)

    def run(out):
        args = argparse.Namespace(config=str(config), profile="smoke", init=str(stage_env["align"]),
                                  data=str(stage_env["data"]), turns="multi", method="gspo",
                                  reward="char", vision_frozen="true", seed=0, out=str(out),
                                  recipe="test/rft", max_steps=4)
        return main(args, load_context(str(config), "smoke"))

    assert run(tmp_path / "whole") == 0
    stop_after_step(monkeypatch, grpo, 3)
    with pytest.raises(Stop):
        run(tmp_path / "cut")
    monkeypatch.undo()
    assert (tmp_path / "cut" / "model.resume" / "checkpoint-2").is_dir()
    assert run(tmp_path / "cut") == 0
    whole, cut = read_state_dict(tmp_path / "whole" / "model"), read_state_dict(tmp_path / "cut" / "model")
    init = read_state_dict(stage_env["align"])
    assert whole.keys() == init.keys() == cut.keys()
    assert all(torch.equal(whole[k], cut[k]) for k in whole)
    lm = {k for k in whole if k.startswith("model.language_model.") and not torch.equal(whole[k], init[k])}
    assert lm and all(k.endswith(("q_proj.weight", "v_proj.weight")) for k in lm)
    assert not (tmp_path / "cut" / "model.resume").exists()
