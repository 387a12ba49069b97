"""`sizes`: the paper's architectures built on the meta device from their published configs,
their parameter counts checked against the layer formulas and the paper's 5.74 B."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from socialnav_moe import cli
from socialnav_moe.analysis import sizes as S

CONFIG = str(Path(__file__).resolve().parents[1] / "config.yaml")
PAPER = {"phi": "microsoft/phi-2", "qwen": "Qwen/Qwen1.5-1.8B",
         "stablelm": "stabilityai/stablelm-2-1_6b", "siglip": "google/siglip-so400m-patch14-384",
         "clip": "openai/clip-vit-large-patch14-336"}


def _n(module) -> int:
    return sum(p.numel() for p in module.parameters())


def phi2_formula(V=51200, H=2560, I=10240, L=32) -> int:
    """Phi-2 without its LM head, by its layers: embeddings; per layer q, k, v, dense (with
    biases), fc1, fc2 (with biases) and one LayerNorm; the final LayerNorm."""
    per_layer = 4 * (H * H + H) + (H * I + I) + (I * H + H) + 2 * H
    return V * H + L * per_layer + 2 * H


def siglip_formula(H=1152, I=4304, L=27, image=384, patch=14) -> int:
    """SigLIP's vision tower without its pooling head: patch embedding (conv with bias),
    position embeddings, per layer q, k, v, out (with biases), two LayerNorms and the MLP, and the
    post LayerNorm."""
    patches = (image // patch) ** 2
    per_layer = 4 * (H * H + H) + 2 * 2 * H + (H * I + I) + (I * H + H)
    return (3 * patch * patch * H + H) + patches * H + L * per_layer + 2 * H


def test_the_meta_model_matches_the_layer_formulas():
    slm, vision = S.published_config(PAPER["phi"]), S.published_config(PAPER["siglip"])
    model = S.meta_model(slm, vision)
    assert next(model.parameters()).is_meta
    assert _n(model.model.language_model) == phi2_formula()
    assert _n(model.model.vision_tower) == siglip_formula()
    assert _n(model.lm_head) == 51200 * 2560
    H_v, H = 1152, 2560                                      # projector: Linear-GELU-Linear
    assert _n(model.model.multi_modal_projector) == (H_v * H + H) + (H * H + H)


def test_experts_add_their_ffns_and_top_k_sets_the_active_count():
    slm, vision = S.published_config(PAPER["phi"]), S.published_config(PAPER["siglip"])
    dense = _n(S.meta_model(slm, vision))
    ffn, layers, router = 2560 * 10240 + 10240 + 10240 * 2560 + 2560, 16, 2560 * 4
    from socialnav_moe.model.moe import param_counts

    counts = param_counts(S.meta_model(slm, vision, (4, 1)))
    assert counts["total"] == dense + layers * (3 * ffn + router)      # alternate layers: 16 of 32
    assert counts["active"] == dense + layers * router
    assert param_counts(S.meta_model(slm, vision, (4, 2)))["active"] == counts["active"] + layers * ffn


def test_final_recipe_is_the_papers_size_and_the_stages_train_what_they_should(capsys, tmp_path):
    out = tmp_path / "sizes.json"
    assert cli.main(["sizes", "--config", CONFIG, "--profile", "paper", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "final recipe: 5.72 B" in printed
    rows = json.loads(out.read_text())["architectures"]
    final = rows[0]
    assert (final["slm"], final["vision"], final["experts"], final["top_k"]) == ("phi", "siglip", 4, 1)
    assert final["params_total"] == pytest.approx(5.74e9, rel=0.01)
    t = final["trainable"]
    assert t["align"] == 1152 * 2560 + 2560 + 2560 * 2560 + 2560                # the projector
    assert t["sft"] == final["params_dense"] - siglip_formula()                 # tower frozen
    assert t["moeft"] == final["params_total"] - final["params_dense"] + 16 * (2560 * 10240 * 2 + 10240 + 2560)
    gb = final["memory_gb_estimate"]
    assert gb["align"] < gb["sft"] < gb["rft"] and gb["sft"] == pytest.approx(
        (final["params_dense"] * 4 + t["sft"] * 12) / 1e9, abs=0.05)
    assert {(r["slm"], r["vision"]) for r in rows} >= {("phi", "clip"), ("qwen", "siglip"),
                                                        ("stablelm", "siglip")}


def test_gpu_hours_follow_the_paper_settings_and_the_stated_assumptions(capsys, tmp_path):
    """The estimate of the final recipe's GPU time per stage, recomputed by hand from the paper's
    settings: LLaVA-558K once, 530 SFT/MoEFT samples for 20 epochs, 3 RFT epochs of 8 samples
    a prompt, and the assumptions printed beside it."""
    out = tmp_path / "sizes.json"
    assert cli.main(["sizes", "--config", CONFIG, "--profile", "paper", "--out", str(out)]) == 0
    assert "GPU hours on one H100 SXM (estimate" in capsys.readouterr().out
    report = json.loads(out.read_text())
    a, final = report["assumed"], report["architectures"][0]
    tower = siglip_formula()
    lm = final["params_active"] - tower
    assert final["tower_params"] == tower and final["image_tokens"] == 27 * 27
    speed = a["peak_flops"] * a["mfu"]
    align = 558_128 * (8 * lm * (729 + 64) + 2 * tower * 729) / speed       # checkpointed: 8
    sft = 530 * 20 * (8 * lm * (729 + 512) + 2 * tower * 729) / speed
    decode = 530 * 3 * 128 * (lm + tower) * 4 / a["bandwidth_bytes_s"]
    rft = 530 * 3 * 8 * (8 * lm * (729 + 512) + 2 * tower * 729) / speed + decode
    hours = final["gpu_hours_estimate"]
    assert hours == pytest.approx({"align": align / 3600, "sft": sft / 3600, "moeft": sft / 3600,
                                   "rft": rft / 3600}, abs=0.006)
    assert 1 < hours["align"] < 24 and hours["sft"] < hours["align"]


def test_a_local_checkpoint_folder_is_read_before_the_transcription(tmp_path):
    from transformers import PhiConfig

    PhiConfig(vocab_size=100, hidden_size=32, intermediate_size=64, num_hidden_layers=2,
              num_attention_heads=4).save_pretrained(tmp_path / "phi")
    assert S.published_config(str(tmp_path / "phi")).hidden_size == 32
    assert S.published_config(PAPER["phi"]).hidden_size == 2560


def test_an_unknown_checkpoint_or_a_profile_without_checkpoints_is_one_line(capsys):
    from socialnav_moe.errors import InputError

    with pytest.raises(InputError, match="no published config"):
        S.published_config("someone/else")
    assert cli.main(["sizes", "--config", CONFIG, "--profile", "tiny"]) == 2
    assert "names no checkpoints" in capsys.readouterr().err
