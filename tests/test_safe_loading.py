"""Weights come only from safetensors: a model folder that offers a pickle (pytorch_model.bin)
is refused by every loader, and the pickle is never unpickled (issue 16, item 5)."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest


class _Bomb:
    """Unpickling this writes a marker file: proof that a loader ran the pickle."""

    def __init__(self, marker: Path):
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "unpickled"))


@pytest.fixture(params=["bomb", "state_dict"])
def folders(tmp_path, request):
    """A tiny tower, LM and VLM folder each, whose weights are a pickle instead of safetensors
    (the configs are real): a bomb, or the folder's own genuine state dict saved by torch.save
    (which torch.load(weights_only=True) would accept); and the marker the bomb would write."""
    import torch
    from safetensors.torch import load_file
    from transformers import AutoModelForCausalLM, GPT2Config

    from socialnav_moe.model import build, weights
    from socialnav_moe.model.tokenizer import train_tokenizer
    from socialnav_moe.settings import VisionSizes
    from socialnav_moe.train.vision.tower import build_tower

    marker = tmp_path / "MARKER"
    sizes = dict(hidden=32, layers=2, heads=4, intermediate=64, image_size=32, patch=8,
                 vision_hidden=32, vision_layers=1, vision_heads=4, vision_intermediate=64,
                 max_positions=128)
    out = {"tower": tmp_path / "tower", "lm": tmp_path / "lm", "vlm": tmp_path / "vlm"}
    build_tower("siglip", VisionSizes(image_size=32, patch=8, hidden=32, layers=1, heads=4,
                                      intermediate=64), seed=0).save_pretrained(out["tower"])
    AutoModelForCausalLM.from_config(GPT2Config(n_layer=1, n_embd=16, n_head=2, vocab_size=64,
                                                bos_token_id=0, eos_token_id=0)
                                     ).save_pretrained(out["lm"])
    tokenizer = train_tokenizer(["The robot should slow down.", "A person walks ahead."] * 5, 300)
    model = build.build("phi", "siglip", sizes, tokenizer, seed=0)
    weights.save(model, build.make_processor(tokenizer, model.config), out["vlm"])
    for folder in out.values():
        (weights,) = folder.glob("*.safetensors")           # the real thing was written ...
        state = load_file(str(weights))
        weights.unlink()                                    # ... and replaced by a pickle
        if request.param == "bomb":
            with open(folder / "pytorch_model.bin", "wb") as fh:
                pickle.dump(_Bomb(marker), fh)
        else:
            torch.save(state, folder / "pytorch_model.bin")
        assert not marker.exists()
    return out, marker


def test_every_loader_refuses_a_pickle_and_never_runs_it(folders):
    from transformers import AutoModel

    from socialnav_moe.errors import InputError
    from socialnav_moe.model import build, weights
    from socialnav_moe.train.lm_pretrain import load_lm
    from socialnav_moe.train.vision.tower import load_tower

    out, marker = folders
    loaders = {
        "tower": lambda: load_tower(out["tower"], "siglip"),
        "pretrained tower": lambda: build.load_vision_tower(str(out["tower"])),
        "pretrained LM": lambda: load_lm(out["lm"]),
        "stage model": lambda: weights.load(out["vlm"]),
        "bertscore-style AutoModel": lambda: AutoModel.from_pretrained(str(out["lm"]),
                                                                       use_safetensors=True),
    }
    for name, load in loaders.items():
        with pytest.raises((OSError, weights.CheckpointError, InputError, ValueError)):
            load()
        assert not marker.exists(), f"{name} unpickled the weights"
