"""The greedy decoder of one dialogue turn, reusing each dialogue's key/value cache.

A batch of dialogues (left padding) is decoded by a greedy loop over the model's forward (the
tokens of ``model.generate(do_sample=False)``, tested), so that a dialogue leaves the batch once
its answer has ended. After each turn every dialogue keeps its own cache (:class:`RowCache`:
ids, keys, values). The next turn's context is tokenized from text, as re-encoding would, and
compared with the cached ids: the common prefix is reused (an answer that re-tokenizes
differently is re-encoded from the first difference), only the rest is fed, the image never
again. The caches are packed right-aligned into one batch cache, and position ids are the
cumulative sum of the attention mask, so padding never shifts positions. Used by
:mod:`socialnav_moe.evaluate.predict` (whole dialogues) and the RFT stage.
"""

from __future__ import annotations

import time
from dataclasses import dataclass


# ----------------------------------------------------------------------------- prompts
def with_image(messages: list[dict], image) -> list[dict]:
    """TRL's structured form: the image part before the first user text."""
    out = [dict(m) for m in messages]
    out[0] = {"role": "user", "content": [{"type": "image", "image": image},
                                          {"type": "text", "text": out[0]["content"]}]}
    for m in out[1:]:
        m["content"] = [{"type": "text", "text": m["content"]}]
    return out


# ----------------------------------------------------------------------------- one turn
@dataclass
class RowCache:
    """One dialogue's cached context: its token ids ``[n]`` and, per layer, keys and values
    ``[heads, n, head_dim]``."""

    ids: object
    keys: list
    values: list

    def prefix(self, n: int) -> "RowCache":
        return RowCache(self.ids[:n], [k[:, :n] for k in self.keys], [v[:, :n] for v in self.values])


@dataclass
class Turn:
    answers: list[str]
    rows: list[RowCache]     # the context of each conversation after its answer
    routing: object          # [B, MoE layers, experts] counts of generated tokens, or None
    seconds: float           # wall time of the whole batch


_CACHE = None


def new_cache():
    """An empty key/value cache whose layers grow in place (capacity doubling), not by
    ``DynamicLayer``'s ``torch.cat`` of the whole cache per token (half the decoding time)."""
    global _CACHE
    if _CACHE is None:
        from transformers.cache_utils import Cache, DynamicCache, DynamicLayer

        class GrowingLayer(DynamicLayer):
            _buf = None

            def update(self, key_states, value_states, *args, **kwargs):
                if not self.is_initialized:
                    self.lazy_initialization(key_states, value_states)
                n, add = self.keys.shape[-2] if self.keys.numel() else 0, key_states.shape[-2]
                buf = self._buf
                if buf is None or buf[0].data_ptr() != self.keys.data_ptr() \
                        or n + add > buf[0].shape[-2] or buf[0].shape[0] != key_states.shape[0]:
                    shape = (*key_states.shape[:2], max(2 * (n + add), 64), key_states.shape[-1])
                    buf = self._buf = tuple(key_states.new_empty(shape) for _ in range(2))
                    if n:
                        buf[0][..., :n, :], buf[1][..., :n, :] = self.keys, self.values
                buf[0][..., n:n + add, :], buf[1][..., n:n + add, :] = key_states, value_states
                self.keys, self.values = buf[0][..., :n + add, :], buf[1][..., :n + add, :]
                return self.keys, self.values

        class GrowingCache(DynamicCache):
            def __init__(self):
                Cache.__init__(self, layer_class_to_replicate=GrowingLayer)

        _CACHE = GrowingCache
    return _CACHE()


def _encode(processor, conversations: list[list[dict]], images: list):
    """Unpadded token ids of each conversation (with the generation prompt) and pixel values."""
    batch = [with_image(c, img) for c, img in zip(conversations, images)]
    inputs = processor.apply_chat_template(
        batch, add_generation_prompt=True, tokenize=True, return_dict=True, return_tensors="pt",
        processor_kwargs={"padding": True, "padding_side": "left"})
    mask = inputs["attention_mask"].bool()
    return [row[m] for row, m in zip(inputs["input_ids"], mask)], inputs["pixel_values"]


def _reuse(cached: RowCache, ids) -> RowCache:
    """The longest cached prefix equal to the new context ``ids`` (at least one token left to feed)."""
    n = min(len(cached.ids), len(ids) - 1)
    same = cached.ids[:n] == ids[:n]
    return cached.prefix(n if bool(same.all()) else int((~same).nonzero()[0]))


def _pack(rows: list[RowCache], device):
    """A batch cache of the rows' contexts, right-aligned (left padding): cache, ids, valid."""
    import torch

    width = max(len(r.ids) for r in rows)
    ids = torch.zeros((len(rows), width), dtype=torch.long)
    valid = torch.zeros((len(rows), width), dtype=torch.bool)
    cache = new_cache()
    for layer in range(len(rows[0].keys)):
        k0 = rows[0].keys[layer]
        keys = k0.new_zeros((len(rows), k0.shape[0], width, k0.shape[-1]))
        values = keys.clone()
        for i, r in enumerate(rows):
            n = len(r.ids)
            keys[i, :, width - n:], values[i, :, width - n:] = r.keys[layer], r.values[layer]
            if layer == 0:
                ids[i, width - n:], valid[i, width - n:] = r.ids, True
        cache.update(keys.to(device), values.to(device), layer)
    return cache, ids, valid


def _unpack(cache, ids, valid, j: int, length: int) -> RowCache:
    """Row ``j``'s valid cached positions among the first ``length`` of the batch cache."""
    sel = valid[j, :length].to(cache.layers[0].keys.device)
    return RowCache(ids[j, :length][valid[j, :length]],
                    [layer.keys[j, :, :length][:, sel] for layer in cache.layers],
                    [layer.values[j, :, :length][:, sel] for layer in cache.layers])


def _count_routing(blocks, counts, rows, live) -> None:
    """Add the top-1 expert of the last position of the last forward, per MoE layer."""
    for layer, block in enumerate(blocks):
        top1 = block.last_routing[:, -1].cpu()
        counts[rows[live], layer, top1[live]] += 1


def _batch_inputs(processor, model, conversations, images, cached):
    """Tokenize the conversations; pack the reusable cached prefixes. Returns the batch cache,
    every position's token id and validity ``[B, L]`` (the not-yet-fed tokens last, left
    padded) and the number of tokens to feed."""
    import torch

    pad = processor.tokenizer.pad_token_id
    full, pixel_values = _encode(processor, conversations, images)
    b = len(full)
    if cached is None:
        cache, ids, valid, new = new_cache(), torch.zeros((b, 0), dtype=torch.long), \
            torch.zeros((b, 0), dtype=torch.bool), full
    else:
        rows = [_reuse(c, x) for c, x in zip(cached, full)]
        new = [x[len(r.ids):] for r, x in zip(rows, full)]
        cache, ids, valid = _pack(rows, model.device)
    width = max(len(x) for x in new)
    new_ids = torch.full((b, width), pad, dtype=torch.long)
    new_valid = torch.zeros((b, width), dtype=torch.bool)
    for i, x in enumerate(new):
        new_ids[i, width - len(x):], new_valid[i, width - len(x):] = x, True
    if cached is not None and bool((new_ids[new_valid] == model.config.image_token_id).any()):
        raise RuntimeError("the cached context lost the image tokens")
    extra = {"pixel_values": pixel_values.to(model.device, model.dtype)} if cached is None else {}
    return cache, torch.cat([ids, new_ids], 1), torch.cat([valid, new_valid], 1), width, extra


def _eos_ids(model, tok):
    import torch

    ids = {tok.eos_token_id}
    gen = getattr(getattr(model, "generation_config", None), "eos_token_id", None)
    ids |= set(gen if isinstance(gen, list) else [gen])
    return torch.tensor(sorted(i for i in ids if i is not None))


def generate_turn(model, processor, conversations: list[list[dict]], images: list,
                  cached: list[RowCache] | None = None, max_new_tokens: int | list[int] = 64) -> Turn:
    """Greedy next assistant turn of each conversation (one batch), continuing the ``cached``
    contexts of the previous turn when given (else encoding from scratch, with the image).
    ``max_new_tokens``: one cap, or one per conversation. A row leaves the batch once it has
    ended its answer (rows are dropped in groups of a quarter of the batch)."""
    import torch

    from socialnav_moe.model.moe import moe_blocks

    t0 = time.perf_counter()
    tok, dev = processor.tokenizer, model.device
    eos = _eos_ids(model, tok)
    cache, ids, valid, n_feed, extra = _batch_inputs(processor, model, conversations, images, cached)
    b = len(conversations)
    caps = torch.as_tensor(max_new_tokens if isinstance(max_new_tokens, list) else [max_new_tokens] * b)
    blocks = moe_blocks(model)
    counts = torch.zeros((b, len(blocks), blocks[0].num_experts if blocks else 0), dtype=torch.long)
    glob = torch.arange(b)                        # batch row -> conversation
    live = torch.ones(b, dtype=torch.bool)        # still answering
    ended_at = torch.zeros(b, dtype=torch.long)   # cache length when a row ended
    gen: list[list[int]] = [[] for _ in range(b)]
    done: dict[int, RowCache] = {}
    feed = ids[:, -n_feed:]
    with torch.no_grad():
        for step in range(int(caps.max())):
            pos = (valid.long().cumsum(1) - 1).clamp(min=0)[:, -feed.shape[1]:]
            out = model(input_ids=feed.to(dev), attention_mask=valid.long().to(dev),
                        position_ids=pos.to(dev), cache=cache, use_cache=True, logits_to_keep=1,
                        **extra)
            extra = {}
            nxt = out.logits[:, -1].argmax(-1).cpu()
            _count_routing(blocks, counts, glob, live)
            for j in live.nonzero().squeeze(1).tolist():
                gen[int(glob[j])].append(int(nxt[j]))
            ending = live & (torch.isin(nxt, eos) | (step + 1 >= caps[glob]))
            ended_at[ending] = ids.shape[1]
            live &= ~ending
            drop = ~live
            if bool(drop.all()) or int(drop.sum()) >= max(1, len(live) // 4):
                for j in drop.nonzero().squeeze(1).tolist():
                    done[int(glob[j])] = _unpack(cache, ids, valid, j, int(ended_at[j]))
                if bool(drop.all()):
                    break
                keep = live.nonzero().squeeze(1)
                cache.batch_select_indices(keep.to(dev))
                ids, valid, glob, live, ended_at, nxt = (ids[keep], valid[keep], glob[keep],
                                                         live[keep], ended_at[keep], nxt[keep])
            feed = torch.where(live, nxt, tok.pad_token_id)[:, None]
            ids = torch.cat([ids, feed], 1)
            valid = torch.cat([valid, live[:, None]], 1)
    answers = [tok.decode(g, skip_special_tokens=True).strip() for g in gen]
    return Turn(answers, [done[i] for i in range(b)], counts if blocks else None,
                time.perf_counter() - t0)


def generate_batch(model, processor, conversations: list[list[dict]], images: list,
                   max_new_tokens: int = 64, batch_size: int = 16) -> list[str]:
    """Greedy next assistant turn of each conversation, encoded from scratch, in batches."""
    answers: list[str] = []
    for i in range(0, len(conversations), batch_size):
        answers += generate_turn(model, processor, conversations[i:i + batch_size],
                                 images[i:i + batch_size], None, max_new_tokens).answers
    return answers
