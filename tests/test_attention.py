"""Unpadded causal attention (model.attention): the same losses and gradients as SDPA on
right-padded batches, SDPA itself on every other call, and the model's own setting restored."""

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


def _loss_and_grads(model, batch, unpadded: bool, counter=None):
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
    original = attention.right_padded_lengths

    def counted(mask):
        result = original(mask)
        calls["fast" if result is not None else "fallback"] += 1
        return result
    monkeypatch.setattr(attention, "right_padded_lengths", counted)
    return calls


def test_lengths_of_a_right_padded_causal_mask():
    from transformers.masking_utils import sdpa_mask

    lengths = torch.tensor([5, 3, 0, 5])
    mask = torch.arange(5)[None, :] < lengths[:, None]
    four_d = sdpa_mask(batch_size=4, q_length=5, kv_length=5,
                       attention_mask=mask, allow_is_causal_skip=False)
    assert attention.right_padded_lengths(four_d) == [5, 3, 0, 5]
    # an independent construction: causal and key-padding masks by explicit loops
    manual = torch.zeros(4, 1, 5, 5, dtype=torch.bool)
    for b, n in enumerate(lengths.tolist()):
        for q in range(5):
            for k in range(5):
                manual[b, 0, q, k] = k <= q and k < n
    assert attention.right_padded_lengths(manual) == [5, 3, 0, 5]


def test_other_masks_are_not_taken_for_right_padded_causal():
    causal = torch.ones(4, 4, dtype=torch.bool).tril()
    left = causal.clone()[None, None].repeat(2, 1, 1, 1)
    left[1, 0, :, 0] = False  # a left-padded second sequence
    assert attention.right_padded_lengths(left) is None
    full = torch.ones(2, 1, 4, 4, dtype=torch.bool)  # bidirectional
    assert attention.right_padded_lengths(full) is None
    assert attention.right_padded_lengths(None) is None
    assert attention.right_padded_lengths(torch.zeros(2, 1, 4, 4)) is None  # a float mask
    assert attention.right_padded_lengths(causal[None, None][:, :, :3]) is None  # not square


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


def test_left_padding_and_generation_use_sdpa(tokenizer, monkeypatch):
    lm = build_lm("phi", SIZES, tokenizer, seed=1).eval()
    ids, mask = _padded([8, 5], 8, len(tokenizer), left=True)
    with torch.no_grad():
        want = lm(input_ids=ids, attention_mask=mask).logits
        calls = _count_fast_calls(monkeypatch)
        with attention.unpadded_attention(lm):
            got = lm(input_ids=ids, attention_mask=mask).logits
            gen = lm.generate(input_ids=ids, attention_mask=mask, max_new_tokens=3, do_sample=False)
        assert calls["fast"] == 0
        ref = lm.generate(input_ids=ids, attention_mask=mask, max_new_tokens=3, do_sample=False)
    torch.testing.assert_close(got, want)
    assert torch.equal(gen, ref)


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
