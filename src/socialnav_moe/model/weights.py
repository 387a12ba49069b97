"""Save / load a stage's VLM directory (safetensors weights, config with the MoE settings, processor).

``save`` writes ``model.save_pretrained`` (transformers 5 always writes safetensors; we pass
``save_original_format=False`` so the tensor names are the module names) plus the processor or
tokenizer, into a temporary sibling renamed into place (:func:`socialnav_moe.io.atomic_path`).

``load`` keeps the dtype of every saved tensor. It does not trust ``from_pretrained`` (it
silently re-initialises modules it does not know, such as our MoE blocks): it rebuilds
``LlavaForConditionalGeneration`` from ``config.json`` without weight init, re-creates the MoE
blocks from ``config.socialnav_moe``, reads every safetensors file, and raises
:class:`CheckpointError` naming any missing, unexpected or wrongly-shaped tensor. The only keys
allowed to be absent are tied duplicates (a parameter that shares its storage with a loaded
one, e.g. a tied ``lm_head.weight``).
"""

from __future__ import annotations

import json
from pathlib import Path

WEIGHTS_INDEX = "model.safetensors.index.json"
WEIGHTS_FILE = "model.safetensors"


class CheckpointError(RuntimeError):
    """A model directory whose tensors do not match the structure its config describes."""


def save(model, processor_or_tokenizer, path) -> Path:
    """Write ``model`` (+ its processor/tokenizer, may be None) to the directory ``path``
    atomically; in a distributed launch only rank 0 writes (every rank holds the same weights)."""
    from socialnav_moe.io import atomic_path
    from socialnav_moe.proc import is_main_process

    path = Path(path)
    if not is_main_process():
        return path
    with atomic_path(path, is_dir=True) as tmp:
        model.save_pretrained(tmp, save_original_format=False)
        if processor_or_tokenizer is not None:
            processor_or_tokenizer.save_pretrained(tmp)
    return path


def weight_files(path) -> list[Path]:
    """The safetensors files of a model directory (single file or sharded with an index)."""
    path = Path(path)
    if (path / WEIGHTS_INDEX).is_file():
        index = json.loads((path / WEIGHTS_INDEX).read_text(encoding="utf-8"))
        return sorted({path / name for name in index["weight_map"].values()})
    if (path / WEIGHTS_FILE).is_file():
        return [path / WEIGHTS_FILE]
    raise CheckpointError(f"{path}: no {WEIGHTS_FILE} or {WEIGHTS_INDEX}")


def read_state_dict(path) -> dict:
    """All tensors of a model directory as one ``{name: tensor}`` dict."""
    from safetensors.torch import load_file

    state: dict = {}
    for f in weight_files(path):
        state.update(load_file(str(f)))
    return state


def _storage_groups(model) -> dict[str, set[str]]:
    """For each state-dict key, the keys that share its storage (tied weights)."""
    by_ptr: dict[tuple, set[str]] = {}
    keys: dict[str, tuple] = {}
    for name, t in model.state_dict(keep_vars=True).items():
        ptr = (t.data_ptr(), tuple(t.shape)) if t.numel() else (id(t), ())
        keys[name] = ptr
        by_ptr.setdefault(ptr, set()).add(name)
    return {name: by_ptr[ptr] for name, ptr in keys.items()}


def check_keys(model, state: dict, where: str = "checkpoint") -> None:
    """Raise :class:`CheckpointError` unless ``state`` fills ``model`` exactly (tied duplicates aside)."""
    expected = model.state_dict()
    groups = _storage_groups(model)
    missing = sorted(k for k in expected if k not in state and not (groups[k] & state.keys()))
    unexpected = sorted(k for k in state if k not in expected)
    shapes = sorted(f"{k}: saved {tuple(state[k].shape)} vs model {tuple(expected[k].shape)}"
                    for k in state if k in expected and state[k].shape != expected[k].shape)
    problems = []
    if missing:
        problems.append(f"missing keys {missing}")
    if unexpected:
        problems.append(f"unexpected keys {unexpected}")
    if shapes:
        problems.append(f"shape mismatches {shapes}")
    if problems:
        raise CheckpointError(f"{where}: " + "; ".join(problems))


def model_from_config(path):
    """An un-initialised ``LlavaForConditionalGeneration`` with the structure ``config.json`` describes."""
    from transformers import AutoConfig, LlavaForConditionalGeneration
    from transformers.initialization import no_init_weights

    from .build import apply_lm_head_bias
    from .moe import CONFIG_KEY, apply_moe_structure

    config = AutoConfig.from_pretrained(str(path))
    with no_init_weights():
        model = LlavaForConditionalGeneration(config)
        apply_lm_head_bias(model)
    settings = getattr(config, CONFIG_KEY, None)
    if settings:
        apply_moe_structure(model, settings)
    return model


def load_processor(path):
    """The saved ``LlavaProcessor`` if the directory has one, else the tokenizer, else None."""
    path = Path(path)
    if (path / "processor_config.json").is_file() or (path / "preprocessor_config.json").is_file():
        from transformers import AutoProcessor

        return AutoProcessor.from_pretrained(str(path))
    if (path / "tokenizer_config.json").is_file() or (path / "tokenizer.json").is_file():
        from transformers import AutoTokenizer

        return AutoTokenizer.from_pretrained(str(path))
    return None


def load(path):
    """``(model, processor_or_tokenizer)`` from a directory written by :func:`save`, MoE layers included.

    Raises :class:`CheckpointError` on any missing/unexpected/mis-shaped tensor. The model is in
    eval mode, on the CPU, and every tensor keeps the dtype it was saved in (``assign=True``: a
    model saved with fp32 weights loads in fp32, a bf16 one in bf16, a mixed one mixed), so the
    precision policy of the stage that wrote it carries over to the next.
    """
    path = Path(path)
    if not (path / "config.json").is_file():
        raise CheckpointError(f"{path}: not a model directory (no config.json)")
    model = model_from_config(path)
    state = read_state_dict(path)
    check_keys(model, state, where=str(path))
    model.load_state_dict(state, strict=False, assign=True)
    if getattr(model.config, "tie_word_embeddings", False):
        model.tie_weights()
    if (path / "generation_config.json").is_file():
        from transformers import GenerationConfig

        model.generation_config = GenerationConfig.from_pretrained(str(path))
    return model.eval(), load_processor(path)
