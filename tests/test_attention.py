"""Unpadded causal attention (model.attention): the same losses and gradients as SDPA on right-
and left-padded batches, SDPA itself on every other call, and the model's own setting restored."""

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from test_model import TEXTS  # noqa: E402

from socialnav_moe.model import attention  # noqa: E402
from socialnav_moe.model.build import build, build_lm, make_processor  # noqa: E402
from socialnav_moe.model.tokenizer import train_tokenizer  # noqa: E402

SIZES = dict(hidden=32, layers=2, heads=4, intermediate=64, image_size=32, patch=8, vision_hidden=32,
             vision_layers=2, vision_heads=4, vision_intermediate=64, max_positions=256)


@pytest.fixture(scope="module")
def tokenizer():
    return train_tokenizer(TEXTS, 320)


def _padded(lengths, size, vocab, left=False, seed=0):
    g = torch.Generator().manual_seed(seed)
    ids = torch.randint(5, vocab, (len(lengths), size), generator=g)
    mask = torch.zeros(len(lengths), size, dtype=torch.long)
    for i, n in enumerate(lengths):
        if left:
            mask[i, size - n:] = 1
        else:
            mask[i, :n] = 1
    return ids, mask


def _loss_and_grads(model, batch, unpadded: bool):
    model.zero_grad(set_to_none=True)
    with attention.unpadded_attention(model, enabled=unpadded):
        out = model(**batch, use_cache=False)
        logits = out.logits
        mask = batch["attention_mask"].bool()
        loss = logits[mask].float().logsumexp(-1).mean()  # any function of the real positions
        loss.backward()
    grads = {n: p.grad.clone() for n, p in model.named_parameters() if p.grad is not None}
    return logits.detach()[mask], loss.detach(), grads


def _count_fast_calls(monkeypatch):
    calls = {"fast": 0, "fallback": 0}
    original = attention.causal_spans

    def counted(mask):
        result = original(mask)
        calls["fast" if result is not None else "fallback"] += 1
        return result
    monkeypatch.setattr(attention, "causal_spans", counted)
    return calls


def _manual_mask(spans, size):
    """Causal attention within each sequence's run of real keys, by explicit loops."""
    mask = torch.zeros(len(spans), 1, size, size, dtype=torch.bool)
    for b, (start, end) in enumerate(spans):
        for q in range(size):
            for k in range(size):
                mask[b, 0, q, k] = k <= q and start <= k < end
    return mask


def test_spans_of_right_left_and_both_padded_masks():
    from transformers.masking_utils import sdpa_mask

    lengths = torch.tensor([5, 3, 0, 5])
    mask = torch.arange(5)[None, :] < lengths[:, None]
    four_d = sdpa_mask(batch_size=4, q_length=5, kv_length=5, attention_mask=mask,
                       allow_is_causal_skip=False)
    assert attention.causal_spans(four_d) == [(0, 5), (0, 3), (0, 0), (0, 5)]
    spans = [(0, 6), (2, 6), (1, 4), (3, 3)]  # full, left-padded, padded on both sides, empty
    assert attention.causal_spans(_manual_mask(spans, 6)) == [(0, 6), (2, 6), (1, 4), (0, 0)]


def test_other_masks_are_not_taken_for_causal_spans():
    holes = _manual_mask([(0, 4), (0, 4)], 4)
    holes[1, 0, :, 1] = False  # a hole in the second sequence's real keys
    assert attention.causal_spans(holes) is None
    full = torch.ones(2, 1, 4, 4, dtype=torch.bool)  # bidirectional
    assert attention.causal_spans(full) is None
    assert attention.causal_spans(None) is None
    assert attention.causal_spans(torch.zeros(2, 1, 4, 4)) is None  # a float mask
    assert attention.causal_spans(full[:, :, :3]) is None  # not square


@pytest.mark.parametrize("slm", ["phi", "qwen", "stablelm"])
def test_language_model_same_loss_and_gradients(tokenizer, slm, monkeypatch):
    lm = build_lm(slm, SIZES, tokenizer, seed=1).train()
    ids, mask = _padded([17, 9, 4, 12], 17, len(tokenizer))
    batch = {"input_ids": ids, "attention_mask": mask}
    logits0, loss0, grads0 = _loss_and_grads(lm, batch, unpadded=False)
    calls = _count_fast_calls(monkeypatch)
    logits1, loss1, grads1 = _loss_and_grads(lm, batch, unpadded=True)
    assert calls["fast"] == SIZES["layers"] and calls["fallback"] == 0
    torch.testing.assert_close(logits1, logits0, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(loss1, loss0, rtol=1e-6, atol=1e-6)
    assert grads1.keys() == grads0.keys()
    for name in grads0:
        torch.testing.assert_close(grads1[name], grads0[name], rtol=1e-4, atol=1e-6, msg=name)
    assert lm.config._attn_implementation == "sdpa"  # restored after the block


def test_left_padded_prompts_and_generation(tokenizer, monkeypatch):
    lm = build_lm("phi", SIZES, tokenizer, seed=1).train()
    ids, mask = _padded([11, 6, 9], 11, len(tokenizer), left=True)
    batch = {"input_ids": ids, "attention_mask": mask}
    logits0, loss0, grads0 = _loss_and_grads(lm, batch, unpadded=False)
    calls = _count_fast_calls(monkeypatch)
    logits1, loss1, grads1 = _loss_and_grads(lm, batch, unpadded=True)
    assert calls["fast"] == SIZES["layers"]
    torch.testing.assert_close(logits1, logits0, rtol=1e-5, atol=1e-5)
    for name in grads0:
        torch.testing.assert_close(grads1[name], grads0[name], rtol=1e-4, atol=1e-6, msg=name)
    lm.eval()
    with torch.no_grad():
        want = lm.generate(input_ids=ids, attention_mask=mask, max_new_tokens=4, do_sample=False)
        with attention.unpadded_attention(lm):
            got = lm.generate(input_ids=ids, attention_mask=mask, max_new_tokens=4, do_sample=False)
    assert torch.equal(got, want)  # the prefill unpadded, every cached step through SDPA


def test_vlm_decoder_only_and_same_loss(tokenizer, monkeypatch):
    model = build("phi", "siglip", SIZES, tokenizer, seed=2).train()
    processor = make_processor(tokenizer, model.config)
    rng = np.random.RandomState(0)
    images = [(rng.rand(32, 32, 3) * 255).astype(np.uint8) for _ in range(3)]
    texts = ["Two pedestrians.", "The robot should slow down and keep to the right side.", "Stop."]
    chats = [[{"role": "user", "content": [{"type": "image", "image": im},
                                           {"type": "text", "text": "What do you see?"}]},
              {"role": "assistant", "content": [{"type": "text", "text": t}]}]
             for im, t in zip(images, texts)]
    batch = dict(processor.apply_chat_template(chats, tokenize=True, return_dict=True, padding=True,
                                               return_tensors="pt"))
    assert (batch["attention_mask"] == 0).any()  # right padding in the batch
    _, loss0, grads0 = _loss_and_grads(model, batch, unpadded=False)
    calls = _count_fast_calls(monkeypatch)
    _, loss1, grads1 = _loss_and_grads(model, batch, unpadded=True)
    assert calls["fast"] == SIZES["layers"]  # the decoder's layers; the tower keeps SDPA
    assert model.config.vision_config._attn_implementation == "sdpa"
    torch.testing.assert_close(loss1, loss0, rtol=1e-6, atol=1e-6)
    for name in grads0:
        torch.testing.assert_close(grads1[name], grads0[name], rtol=1e-4, atol=1e-6, msg=name)
    assert model.config.text_config._attn_implementation == "sdpa"
