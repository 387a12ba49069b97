"""The features ``check-visibility --tower`` probes: what a VLM's projector reads from its tower.

:func:`load` takes a ``pretrain-vision`` tower folder (``.../pretrain_vision/tower``) or a saved
VLM folder (``.../align/model``, ``.../sft/model``: its vision tower) and returns the tower with
the feature layer the VLM reads (``config.vision_feature_layer``; -1 for a bare tower, as
``model/build.py`` sets it). ``train/vision/tower.tower_features(..., kind="tokens",
layer=layer)`` then gives every token of that hidden state, flattened (``tokens x hidden``),
the same tensor LLaVA's projector is fed.
"""

from __future__ import annotations

import json
from pathlib import Path

from socialnav_moe.errors import InputError

VISION_OF = {"siglip_vision_model": "siglip", "clip_vision_model": "clip"}


def _vision(model_type: str, path: Path) -> str:
    if model_type not in VISION_OF:
        raise InputError(path, f"config.json model_type {model_type!r} is not a SigLIP/CLIP tower "
                         "(expected a pretrain-vision tower or a LLaVA model folder)")
    return VISION_OF[model_type]


def load(path: str | Path):
    """(tower in eval mode, vision name, feature layer) of a tower folder or a VLM folder."""
    path = Path(path)
    cfg_file = path / "config.json"
    if not cfg_file.is_file():
        raise InputError(path, "no config.json (not a saved tower or model folder)")
    cfg = json.loads(cfg_file.read_text(encoding="utf-8"))
    if cfg.get("model_type") == "llava":
        from socialnav_moe.model.weights import load as load_model  # strict: MoE layers, Phi's bias

        vision = _vision(cfg["vision_config"]["model_type"], cfg_file)
        model, _ = load_model(path)
        return model.model.vision_tower.eval(), vision, int(cfg.get("vision_feature_layer", -1))
    from socialnav_moe.train.vision.tower import load_tower

    vision = _vision(cfg.get("model_type"), cfg_file)
    return load_tower(path, vision), vision, -1


def standardise(train, held):
    """Both sets scaled by the train set's per-feature mean and standard deviation."""
    mu, sd = train.mean(0), train.std(0) + 1e-5
    return (train - mu) / sd, (held - mu) / sd
