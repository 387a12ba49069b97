"""Unpadded causal attention for training on a CPU: the same numbers as SDPA, less work.

A training batch is padded to its longest dialogue. PyTorch's SDPA then attends every
sequence over the padded length, so a batch costs ``B * L_max^2`` in attention where its real
tokens need ``sum_i L_i^2``: random batches of the tiny profile's corpus dialogues are about 30%
padding, and the attention kernel is about a third of a language-model step on a CPU
(``benchmarks/attention_bench.py`` times the step both ways).

:func:`unpadded_sdpa` is an attention function of transformers' ``AttentionInterface``
(registered as :data:`NAME`). When a call's mask is exactly causal over one run of real tokens
per sequence (right padding, left padding, or an RFT batch's left-padded prompt before its
right-padded completion) with no cache (a training or scoring forward, a prompt's prefill), it
runs SDPA once per sequence on its real tokens with ``is_causal=True`` and no mask; every other
call (a step with a KV cache, a bidirectional mask, grouped KV heads, a sliding window,
dropout) goes to transformers' own SDPA unchanged. Outputs at padded positions are zeros: no
real token attends to them, and no loss reads them.

:func:`unpadded_attention` switches a model's decoder to it for the length of a ``with`` block
and back (the saved ``config.json`` keeps ``sdpa``). Every training stage uses it on a CPU
(``train.common.run_trainer``: SFT-style, GRPO/GSPO, DPO); on a GPU they keep SDPA's kernels.
"""

from __future__ import annotations

from contextlib import contextmanager

NAME = "sdpa_unpadded"

# The mask of the last call and its spans: every layer of one forward gets the same mask.
_last: list = [None, None]


def causal_spans(mask) -> list[tuple[int, int]] | None:
    """Each sequence's real tokens as ``(start, end)`` if ``mask`` (bool ``[B, 1, L, L]``, True =
    attend) is exactly causal over one contiguous run of real tokens per sequence (left padding,
    right padding or both, as a prompt left-padded before its right-padded completion), else
    None. The rows of padded queries are not read."""
    import torch

    if (mask is None or not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool
            or mask.dim() != 4 or mask.shape[1] != 1 or mask.shape[2] != mask.shape[3]):
        return None
    if _last[0] is mask:
        return _last[1]
    size = mask.shape[-1]
    real = mask[:, 0, -1, :]                                        # the last query sees every real key
    counts = real.sum(-1)
    starts = torch.where(counts > 0, real.int().argmax(-1), 0)
    position = torch.arange(size, device=mask.device)
    run = (position[None, :] >= starts[:, None]) & (position[None, :] < (starts + counts)[:, None])
    causal = torch.ones(size, size, dtype=torch.bool, device=mask.device).tril()
    rows = run[:, :, None]
    result = None
    if torch.equal(real, run) and torch.equal(mask[:, 0] & rows, causal[None] & run[:, None, :] & rows):
        result = [(int(a), int(a + n)) for a, n in zip(starts.tolist(), counts.tolist())]
    _last[0], _last[1] = mask, result
    return result


def unpadded_sdpa(module, query, key, value, attention_mask, dropout: float = 0.0,
                  scaling: float | None = None, is_causal: bool | None = None, **kwargs):
    """SDPA per sequence on its real tokens (see the module docstring); ``[B, L, H, D]`` out,
    as transformers' ``sdpa_attention_forward``, to which any other call goes."""
    import torch
    from transformers.integrations.sdpa_attention import sdpa_attention_forward

    spans = None
    plain = (dropout == 0.0 and kwargs.get("sliding_window") is None and kwargs.get("softcap") is None
             and not kwargs.get("output_attentions", False))
    if (plain and query.shape[2] > 1 and query.shape[2] == key.shape[2]
            and key.shape[1] == query.shape[1] and getattr(module, "is_causal", True)):
        spans = causal_spans(attention_mask)
    if spans is None:
        return sdpa_attention_forward(module, query, key, value, attention_mask, dropout=dropout,
                                      scaling=scaling, is_causal=is_causal, **kwargs)
    size = query.shape[2]
    rows = []
    for i, (a, b) in enumerate(spans):
        one = (torch.nn.functional.scaled_dot_product_attention(
            query[i:i + 1, :, a:b], key[i:i + 1, :, a:b], value[i:i + 1, :, a:b], is_causal=True,
            scale=scaling)[0] if b > a else query.new_zeros(query.shape[1], 0, value.shape[-1]))
        # [H, n, D] -> [size, H, D], zeros outside the real tokens (pad and stack: a cheap backward,
        # where writing into one preallocated tensor copies the whole gradient once per sequence)
        rows.append(torch.nn.functional.pad(one.transpose(0, 1), (0, 0, 0, 0, a, size - b)))
    return torch.stack(rows), None


def register() -> str:
    """Register :func:`unpadded_sdpa` (and SDPA's boolean mask for it) under :data:`NAME`."""
    from transformers import AttentionInterface
    from transformers.masking_utils import AttentionMaskInterface, sdpa_mask

    AttentionInterface.register(NAME, unpadded_sdpa)
    AttentionMaskInterface.register(NAME, sdpa_mask)
    return NAME


def _decoder_setting(model, name: str | None = None) -> dict | str:
    """The decoder's attention implementation as ``set_attn_implementation`` takes it: a
    LLaVA model's ``text_config`` only (its tower attends bidirectionally), a causal LM's own.
    ``name``: that implementation instead of the current one."""
    config = model.config
    if "text_config" in getattr(config, "sub_configs", {}):
        return {"text_config": name or config.text_config._attn_implementation}
    return name or config._attn_implementation


@contextmanager
def unpadded_attention(model, enabled: bool = True):
    """Within the block the decoder of ``model`` attends through :func:`unpadded_sdpa`; after it
    (also on an error), its former implementation again."""
    if not enabled:
        yield model
        return
    register()
    base = model.get_base_model() if hasattr(model, "get_base_model") else model  # a peft wrapper's
    before = _decoder_setting(base)
    base.set_attn_implementation(_decoder_setting(base, NAME))
    try:
        yield model
    finally:
        _last[0] = _last[1] = None
        base.set_attn_implementation(before)
