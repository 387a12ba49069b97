"""The VLM: build (tiny configs or published checkpoints), upcycled MoE, tokenizer, save/load.

Nothing heavy is imported here: each name resolves lazily from its submodule on first use, so
``import socialnav_moe.model`` does not import torch or transformers.
"""

from __future__ import annotations

import importlib
import sys
import types

_EXPORTS = {
    "build": "build", "build_pretrained": "build", "make_processor": "build",
    "image_processor": "build", "num_image_tokens": "build", "select_strategy": "build",
    "load_vision_tower": "build",
    "MoEBlock": "moe", "upcycle": "moe", "param_counts": "moe", "collect_aux_loss": "moe",
    "add_aux_loss_to_output": "moe", "routing_by_layer": "moe", "moe_blocks": "moe",
    "router_probs": "moe", "top_k_weights": "moe", "load_balancing_loss": "moe",
    "moe_layer_indices": "moe", "decoder_layers": "moe",
    "train_tokenizer": "tokenizer", "ensure_image_token": "tokenizer", "image_token_id": "tokenizer",
    "IMAGE_TOKEN": "tokenizer", "CHAT_TEMPLATE": "tokenizer",
    "save": "io", "load": "io", "CheckpointError": "io", "check_keys": "io",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        module = importlib.import_module(f"{__name__}.{_EXPORTS[name]}")
        value = getattr(module, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _Package(types.ModuleType):
    """Keeps the function ``build`` as ``socialnav_moe.model.build`` even after the submodule
    ``socialnav_moe.model.build`` is imported (the import system would set the package attribute
    to the submodule). Import the submodule's other names with ``from socialnav_moe.model.build
    import ...``."""

    def __setattr__(self, name, value):
        if isinstance(value, types.ModuleType) and name in _EXPORTS and _EXPORTS[name] == name:
            return  # the submodule stays in sys.modules; the package attribute stays the function
        super().__setattr__(name, value)


sys.modules[__name__].__class__ = _Package


def __dir__():
    return __all__
