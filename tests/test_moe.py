"""The upcycled sparse MoE block: eqs. (11)-(12), load balancing, upcycling, parameter counts."""

import math

import pytest

torch = pytest.importorskip("torch")
from torch import nn  # noqa: E402

from socialnav_moe.model import moe  # noqa: E402

SIZES = dict(hidden=32, layers=4, heads=4, intermediate=64, image_size=32, patch=8, vision_hidden=32,
             vision_layers=2, vision_heads=4, vision_intermediate=64, max_positions=256)


@pytest.fixture(scope="module")
def tokenizer():
    from socialnav_moe.model.tokenizer import train_tokenizer

    return train_tokenizer(["The robot sees two pedestrians walking left. Move forward slowly."] * 20, 300)


def _inputs(model, n_text=6, batch=2, seed=0):
    """Random text ids around one image's placeholder tokens, and random pixels."""
    g = torch.Generator().manual_seed(seed)
    n_img = model.config.image_seq_length
    text = torch.randint(10, model.config.text_config.vocab_size, (batch, n_text), generator=g)
    img = torch.full((batch, n_img), model.config.image_token_id)
    ids = torch.cat([text[:, :1], img, text[:, 1:]], dim=1)
    pixels = torch.randn(batch, 3, 32, 32, generator=g)
    return {"input_ids": ids, "pixel_values": pixels, "attention_mask": torch.ones_like(ids)}


def _build(tokenizer, slm="phi", vision="siglip"):
    from socialnav_moe.model.build import build

    return build(slm, vision, SIZES, tokenizer, seed=0)


def _logits(model, batch):
    with torch.no_grad():
        return model(**batch).logits


# --- eq. (11), eq. (12) and the gate ------------------------------------------------------------

def test_router_probs_is_softmax_over_all_experts():
    logits = torch.tensor([[2.0, 1.0, -2.0]])
    z = sum(math.exp(v) for v in (2.0, 1.0, -2.0))
    expected = torch.tensor([[math.exp(2) / z, math.exp(1) / z, math.exp(-2) / z]])
    assert torch.allclose(moe.router_probs(logits), expected)


def test_top_k_weights_plain_and_renormalised():
    probs = torch.tensor([[0.5, 0.3, 0.2], [0.1, 0.1, 0.8]])
    w, i = moe.top_k_weights(probs, 2)
    assert i.tolist() == [[0, 1], [2, 0]] or i.tolist() == [[0, 1], [2, 1]]
    assert torch.allclose(w[0], torch.tensor([0.5, 0.3]))
    w, _ = moe.top_k_weights(probs, 2, renormalize=True)
    assert torch.allclose(w[0], torch.tensor([0.5 / 0.8, 0.3 / 0.8]))
    assert torch.allclose(w.sum(-1), torch.ones(2))


def _crafted_block(top_k, renormalize):
    """Three distinct linear experts F_i(x) = (i+1) x and a hand-set router on 2-d tokens."""
    block = moe.MoEBlock(nn.Linear(2, 2, bias=False), 2, 3, top_k, renormalize)
    with torch.no_grad():
        for i, e in enumerate(block.experts):
            e.weight.copy_((i + 1) * torch.eye(2))
        block.router.weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0]]))
    return block


@pytest.mark.parametrize("renormalize", [False, True])
def test_eq12_against_hand_computation(renormalize):
    x = torch.tensor([[[2.0, 1.0]]])  # router logits (2, 1, -2)
    z = math.exp(2) + math.exp(1) + math.exp(-2)
    p0, p1 = math.exp(2) / z, math.exp(1) / z
    w0, w1 = (p0 / (p0 + p1), p1 / (p0 + p1)) if renormalize else (p0, p1)
    expected = (w0 * 1 + w1 * 2) * x  # experts 0 and 1 selected
    out = _crafted_block(2, renormalize)(x)
    assert torch.allclose(out, expected, atol=1e-6)
    # top-1: only expert 0 with its (unnormalised) softmax weight, as written in eq. (12)
    assert torch.allclose(_crafted_block(1, False)(x), p0 * x, atol=1e-6)


def test_sparse_dispatch_equals_dense_reference():
    torch.manual_seed(0)
    mlp = nn.Sequential(nn.Linear(8, 16), nn.GELU(), nn.Linear(16, 8))
    block = moe.MoEBlock(mlp, 8, 4, top_k=2, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        for e in block.experts:  # make the experts distinct
            e[0].weight.add_(torch.randn_like(e[0].weight))
        block.router.weight.normal_()
    x = torch.randn(3, 5, 8)
    flat = x.reshape(-1, 8)
    _, w, idx = block.route(flat)
    all_out = torch.stack([e(flat) for e in block.experts], dim=1)
    ref = moe.moe_combine(all_out, w, idx).reshape(3, 5, 8)
    assert torch.allclose(block(x), ref, atol=1e-6)
    assert block.last_routing.shape == (3, 5)
    assert torch.equal(block.last_routing.reshape(-1), idx[:, 0])


# --- load balancing -----------------------------------------------------------------------------

def test_load_balancing_loss_by_hand():
    probs = torch.tensor([[0.9, 0.1], [0.8, 0.2], [0.3, 0.7], [0.6, 0.4]])
    top1 = probs.argmax(-1)  # 0, 0, 1, 0 -> f = (0.75, 0.25); P = (0.65, 0.35)
    loss = moe.load_balancing_loss(probs, top1, 2)
    assert loss.item() == pytest.approx(2 * (0.75 * 0.65 + 0.25 * 0.35))
    uniform = torch.full((4, 4), 0.25)
    assert moe.load_balancing_loss(uniform, torch.tensor([0, 1, 2, 3]), 4).item() == pytest.approx(1.0)


# --- upcycling ----------------------------------------------------------------------------------

def test_identical_experts_scale_dense_output():
    torch.manual_seed(0)
    mlp = nn.Sequential(nn.Linear(8, 16), nn.GELU(), nn.Linear(16, 8))
    x = torch.randn(2, 7, 8)
    dense = mlp(x)
    block = moe.MoEBlock(mlp, 8, 4, top_k=2, generator=torch.Generator().manual_seed(0))
    _, w, _ = block.route(x.reshape(-1, 8))
    scale = w.sum(-1).reshape(2, 7, 1)
    assert torch.allclose(block(x), dense * scale, atol=1e-6)
    block.renormalize = True
    assert torch.allclose(block(x), dense, atol=1e-6)


def test_one_expert_gives_exactly_the_dense_model(tokenizer):
    model = _build(tokenizer)
    batch = _inputs(model)
    before = _logits(model, batch)
    moe.upcycle(model, experts=1, top_k=1)
    assert torch.equal(_logits(model, batch), before)


@pytest.mark.parametrize("slm", ["phi", "qwen", "stablelm"])
def test_renormalised_upcycle_keeps_the_model(tokenizer, slm):
    model = _build(tokenizer, slm)
    batch = _inputs(model)
    before = _logits(model, batch)
    moe.upcycle(model, experts=4, top_k=2, renormalize=True)
    assert torch.allclose(_logits(model, batch), before, atol=1e-5)
    assert model.config.socialnav_moe["layers"] == [0, 2]


def test_layer_modes():
    assert moe.moe_layer_indices(6) == [0, 2, 4]  # MoE-LLaVA "sparse": list(range(L))[::2]
    assert moe.moe_layer_indices(6, "odd") == [1, 3, 5]
    assert moe.moe_layer_indices(3, "all") == [0, 1, 2]
    assert moe.moe_layer_indices(4, [3, 1]) == [1, 3]
    with pytest.raises(ValueError):
        moe.moe_layer_indices(4, [4])


def test_upcycle_copies_weights_and_seeds_router(tokenizer):
    a, b = _build(tokenizer), _build(tokenizer)
    dense_fc1 = a.model.language_model.layers[0].mlp.fc1.weight.clone()
    moe.upcycle(a, 4, 1, seed=3)
    moe.upcycle(b, 4, 1, seed=3)
    block = a.model.language_model.layers[0].mlp
    assert isinstance(block, moe.MoEBlock)
    assert not isinstance(a.model.language_model.layers[1].mlp, moe.MoEBlock)
    for e in block.experts:
        assert torch.equal(e.fc1.weight, dense_fc1)
    assert e.fc1.weight.data_ptr() != block.experts[0].fc1.weight.data_ptr()
    assert torch.equal(block.router.weight, b.model.language_model.layers[0].mlp.router.weight)
    assert block.router.weight.abs().max() < 0.2
    with pytest.raises(ValueError):
        moe.upcycle(a, 4, 1)


def test_gradients_reach_the_router(tokenizer):
    model = _build(tokenizer, "qwen")
    moe.upcycle(model, 4, 2)
    model.train()
    batch = _inputs(model)
    out = model(**batch, labels=batch["input_ids"])
    aux = moe.collect_aux_loss(model)
    assert aux is not None and aux.item() > 0
    blocks = moe.moe_blocks(model)
    assert aux.item() == pytest.approx(sum(0.01 * b.last_aux_loss.item() for b in blocks))
    (out.loss + aux).backward()
    for b in blocks:
        assert b.router.weight.grad is not None and b.router.weight.grad.abs().sum() > 0
    routing = routing_by_layer(model)
    assert sorted(routing) == [0, 2] and routing[0].shape == batch["input_ids"].shape


def routing_by_layer(model: nn.Module) -> dict[int, torch.Tensor]:
    """``{layer index: top-1 expert per token [B, T]}`` of the last forward pass."""
    return {i: layer.mlp.last_routing for i, layer in enumerate(moe.decoder_layers(model))
            if isinstance(layer.mlp, moe.MoEBlock) and layer.mlp.last_routing is not None}


def add_aux_loss_to_output(model: nn.Module):
    """A forward hook adding :func:`moe.collect_aux_loss` to ``output.loss`` in training mode
    (as a trainer that uses the model's own loss would); returns the hook handle."""
    def hook(module, args, output):
        if module.training and getattr(output, "loss", None) is not None:
            aux = moe.collect_aux_loss(module)
            if aux is not None:
                output.loss = output.loss + aux.to(output.loss.dtype)
        return output

    return model.register_forward_hook(hook)


def test_aux_loss_hook_adds_to_model_loss(tokenizer):
    model = _build(tokenizer)
    moe.upcycle(model, 2, 1)
    model.train()
    batch = _inputs(model)
    torch.manual_seed(0)
    plain = model(**batch, labels=batch["input_ids"]).loss
    handle = add_aux_loss_to_output(model)
    with_aux = model(**batch, labels=batch["input_ids"]).loss
    handle.remove()
    assert with_aux.item() == pytest.approx(plain.item() + moe.collect_aux_loss(model).item(), rel=1e-5)


# --- parameter counts ---------------------------------------------------------------------------

def _hand_count_phi_siglip(vocab, s):
    h, i, L = s["hidden"], s["intermediate"], s["layers"]
    hv, iv, Lv, p = s["vision_hidden"], s["vision_intermediate"], s["vision_layers"], s["patch"]
    n_patch = (s["image_size"] // p) ** 2
    attn = 4 * (h * h + h)
    mlp = h * i + i + i * h + h
    text = vocab * h + L * (attn + mlp + 2 * h) + 2 * h + vocab * h  # embed, layers, final LN, lm_head
    vlayer = 4 * (hv * hv + hv) + 2 * 2 * hv + hv * iv + iv + iv * hv + hv
    vision = 3 * p * p * hv + hv + n_patch * hv + Lv * vlayer + 2 * hv
    projector = hv * h + h + h * h + h
    return text + vision + projector, mlp


def test_param_counts_by_hand(tokenizer):
    model = _build(tokenizer)
    total, mlp = _hand_count_phi_siglip(len(tokenizer), SIZES)
    assert moe.param_counts(model) == {"total": total, "active": total}
    E, k, n_moe = 4, 1, SIZES["layers"] // 2
    moe.upcycle(model, E, k)
    router = SIZES["hidden"] * E
    expected_total = total + n_moe * ((E - 1) * mlp + router)
    assert moe.param_counts(model) == {"total": expected_total,
                                       "active": expected_total - n_moe * (E - k) * mlp}


def test_param_counts_qwen_moe_delta(tokenizer):
    model = _build(tokenizer, "qwen")
    dense = moe.param_counts(model)["total"]
    moe.upcycle(model, 4, 2)
    mlp = 3 * SIZES["hidden"] * SIZES["intermediate"]  # gate, up, down; no biases
    counts = moe.param_counts(model)
    assert counts["total"] == dense + 2 * (3 * mlp + 4 * SIZES["hidden"])
    assert counts["active"] == dense + 2 * (1 * mlp + 4 * SIZES["hidden"])
