"""Upcycled sparse mixture-of-experts FFN (paper Sec. III-D, eqs. 11-12; MoE-LLaVA's MoE-Tuning).

A :class:`MoEBlock` replaces the MLP of a decoder layer. Its ``E`` experts start as exact deep
copies of that MLP ("sparse upcycling"); a linear router without bias scores the experts per
token; each token is processed by its top-``k`` experts and their outputs are summed with the
router weights.

Choices (documented here, recorded in ``config.socialnav_moe``):

* Gate weights follow the paper: eq. (11) softmax over *all* E experts, eq. (12) the selected
  probabilities are used as they are (not renormalised), exactly deepspeed's top-1 gate that
  MoE-LLaVA uses. ``renormalize=True`` divides the k selected weights by their sum (deepspeed's
  top-2 gate). With identical experts the upcycled layer therefore outputs ``dense * sum(w)``
  (about ``k/E`` of the dense FFN at a near-uniform router) unless renormalised.
* No capacity limit and no token dropping (dropless routing); router logits in float32.
* Router init: ``N(0, 0.02^2)`` (``initializer_range`` of the LMs) drawn from a ``torch.Generator``
  seeded with ``seed + layer index``, so routing starts near uniform and is reproducible.
* Layers: ``"alternate"`` is MoE-LLaVA's ``moe_mode="sparse"``, ``list(range(L))[::2]``, i.e.
  layers 0, 2, 4, ... (half of the layers; the paper's "alternating FFN design"). ``"odd"`` gives
  1, 3, 5, ...; ``"all"`` every layer; or pass an explicit list of indices.
* Load balancing: the Switch/GShard loss of deepspeed's gates (:func:`load_balancing_loss`),
  summed over MoE layers and scaled by ``aux_loss_coef`` = 0.01 (MoE-LLaVA's
  ``router_aux_loss_coef``) in :func:`collect_aux_loss`. It is computed over every token in the
  batch (padding included), as MoE-LLaVA does.
"""

from __future__ import annotations

import copy
import math
from typing import Iterable

import torch
import torch.nn.functional as F
from torch import nn

CONFIG_KEY = "socialnav_moe"
ROUTER_INIT_STD = 0.02


def router_probs(logits: torch.Tensor) -> torch.Tensor:
    """Eq. (11): ``W(a)_i = exp(f(a)_i) / sum_j exp(f(a)_j)``, softmax over all E experts (float32)."""
    return torch.softmax(logits.float(), dim=-1)


def top_k_weights(probs: torch.Tensor, k: int, renormalize: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """Select the ``k`` largest router probabilities per token: ``(weights, indices)``, both ``[..., k]``.

    As in eq. (12) the weights are the softmax probabilities themselves; with ``renormalize`` they
    are divided by their sum over the k selected experts.
    """
    weights, indices = torch.topk(probs, k, dim=-1)
    if renormalize:
        weights = weights / weights.sum(dim=-1, keepdim=True)
    return weights, indices


def moe_combine(expert_outputs: torch.Tensor, weights: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
    """Eq. (12): ``MoE(a) = sum_{i in top-k} W(a)_i F(a)_i`` (reference, dense form).

    ``expert_outputs`` is ``[N, E, H]`` (every expert applied to every token), ``weights`` and
    ``indices`` are ``[N, k]``. :meth:`MoEBlock.forward` computes the same sum sparsely.
    """
    picked = torch.gather(expert_outputs, 1, indices.unsqueeze(-1).expand(-1, -1, expert_outputs.shape[-1]))
    return (weights.unsqueeze(-1).to(picked.dtype) * picked).sum(dim=1)


def load_balancing_loss(probs: torch.Tensor, top1: torch.Tensor, num_experts: int) -> torch.Tensor:
    """Switch/GShard auxiliary loss ``E * sum_e f_e * P_e`` (deepspeed ``top1gating``/``top2gating``).

    ``f_e`` = fraction of the N tokens whose top-1 expert is ``e`` (``top1``: ``[N]`` indices, no
    gradient), ``P_e`` = mean router probability of expert ``e`` over the tokens (``probs``:
    ``[N, E]``). It equals 1 for perfectly uniform routing and E when one expert takes everything.
    """
    f = F.one_hot(top1, num_experts).float().mean(dim=0)
    p = probs.float().mean(dim=0)
    return num_experts * torch.sum(f * p)


class MoEBlock(nn.Module):
    """Sparse MoE replacement of a decoder layer's MLP (maps ``[..., H]`` to ``[..., H]``)."""

    def __init__(self, mlp: nn.Module, hidden_size: int, num_experts: int, top_k: int = 1,
                 renormalize: bool = False, aux_loss_coef: float = 0.01,
                 generator: torch.Generator | None = None):
        super().__init__()
        if not 1 <= top_k <= num_experts:
            raise ValueError(f"top_k must be in [1, {num_experts}], got {top_k}")
        self.num_experts, self.top_k = int(num_experts), int(top_k)
        self.renormalize, self.aux_loss_coef = bool(renormalize), float(aux_loss_coef)
        self.experts = nn.ModuleList(copy.deepcopy(mlp) for _ in range(num_experts))
        ref = next(mlp.parameters())
        self.router = nn.Linear(hidden_size, num_experts, bias=False, device=ref.device, dtype=ref.dtype)
        init_router(self.router, generator)
        self.last_aux_loss: torch.Tensor | None = None
        self.last_routing: torch.Tensor | None = None

    def route(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Router probabilities ``[N, E]`` (eq. 11) and the top-k ``(weights, indices)`` of tokens ``x``."""
        with torch.autocast(device_type=x.device.type, enabled=False):  # router in float32
            logits = F.linear(x.float(), self.router.weight.float())
        probs = router_probs(logits)
        weights, indices = top_k_weights(probs, self.top_k, self.renormalize)
        return probs, weights, indices

    def dispatch(self, x: torch.Tensor, weights: torch.Tensor, indices: torch.Tensor) -> torch.Tensor:
        """Eq. (12) sparsely: send each token to its k experts, add their weighted outputs.

        The sum is kept in the experts' output dtype (bf16 under autocast)."""
        out = None
        for e, expert in enumerate(self.experts):
            token, slot = torch.nonzero(indices == e, as_tuple=True)
            if token.numel() == 0:
                continue
            if token.numel() == x.shape[0] and self.top_k == 1:  # every token: no gather needed
                y = expert(x)
            else:
                y = expert(x.index_select(0, token))
            w = weights[token, slot].unsqueeze(-1).to(y.dtype)
            if out is None:
                out = y.new_zeros(x.shape[0], y.shape[-1])
            out.index_add_(0, token, y * w)
        return torch.zeros_like(x) if out is None else out

    def forward(self, hidden_states: torch.Tensor) -> torch.Tensor:
        shape = hidden_states.shape
        x = hidden_states.reshape(-1, shape[-1])
        probs, weights, indices = self.route(x)
        out = self.dispatch(x, weights, indices)
        self.last_aux_loss = load_balancing_loss(probs, indices[:, 0].detach(), self.num_experts)
        self.last_routing = indices[:, 0].detach().reshape(shape[:-1])
        return out.reshape(*shape[:-1], out.shape[-1])

    def extra_repr(self) -> str:
        return f"num_experts={self.num_experts}, top_k={self.top_k}, renormalize={self.renormalize}"


def init_router(router: nn.Linear, generator: torch.Generator | None = None, std: float = ROUTER_INIT_STD) -> None:
    """Router init: ``N(0, std^2)`` from ``generator`` (seeded per layer by :func:`upcycle`)."""
    with torch.no_grad():
        w = torch.randn(router.weight.shape, generator=generator, dtype=torch.float32) * std
        router.weight.copy_(w.to(router.weight.dtype))


def decoder_layers(model: nn.Module) -> nn.ModuleList:
    """The decoder layers of the language model inside a LLaVA model (or a bare causal LM)."""
    for path in ("model.language_model.layers", "language_model.layers", "model.layers", "layers"):
        obj = model
        for name in path.split("."):
            obj = getattr(obj, name, None)
            if obj is None:
                break
        if isinstance(obj, nn.ModuleList):
            return obj
    raise ValueError(f"no decoder layers found in {type(model).__name__}")


def text_config(config):
    """The language model's config (``config.text_config`` for LLaVA, else ``config``)."""
    return getattr(config, "text_config", None) or config


def moe_layer_indices(num_layers: int, layers: str | Iterable[int] = "alternate") -> list[int]:
    """Indices of the layers that get an MoE block (see the module docstring for the modes)."""
    if isinstance(layers, str):
        modes = {"alternate": range(0, num_layers, 2), "sparse": range(0, num_layers, 2),
                 "odd": range(1, num_layers, 2), "all": range(num_layers)}
        if layers not in modes:
            raise ValueError(f"unknown MoE layer mode {layers!r}; use one of {sorted(modes)} or a list")
        return list(modes[layers])
    idx = sorted({int(i) for i in layers})
    if not idx or idx[0] < 0 or idx[-1] >= num_layers:
        raise ValueError(f"MoE layer indices {idx} out of range for {num_layers} layers")
    return idx


def upcycle(model: nn.Module, experts: int, top_k: int = 1, renormalize: bool = False,
            layers: str | Iterable[int] = "alternate", seed: int = 0,
            aux_loss_coef: float = 0.01) -> nn.Module:
    """Replace the MLP of the chosen decoder layers by :class:`MoEBlock` upcycled from it, in place.

    Works for Phi, Qwen2 and StableLM layers (each has ``.mlp``). Records the settings in
    ``model.config.socialnav_moe`` so :func:`socialnav_moe.model.weights.load` rebuilds the structure.
    Raises if the model is already upcycled.
    """
    if getattr(model.config, CONFIG_KEY, None):
        raise ValueError("model already has MoE layers")
    blocks = decoder_layers(model)
    idx = moe_layer_indices(len(blocks), layers)
    hidden = text_config(model.config).hidden_size
    for i in idx:
        gen = torch.Generator().manual_seed(int(seed) + i)
        blocks[i].mlp = MoEBlock(blocks[i].mlp, hidden, experts, top_k, renormalize, aux_loss_coef, gen)
    setattr(model.config, CONFIG_KEY, {
        "experts": int(experts), "top_k": int(top_k), "renormalize": bool(renormalize),
        "layers": idx, "aux_loss_coef": float(aux_loss_coef), "seed": int(seed),
        "router_init_std": ROUTER_INIT_STD, "gate": "softmax-topk",
    })
    return model


def apply_moe_structure(model: nn.Module, settings: dict) -> nn.Module:
    """Re-create the MoE blocks described by a saved ``config.socialnav_moe`` (weights not restored)."""
    blocks = decoder_layers(model)
    hidden = text_config(model.config).hidden_size
    for i in settings["layers"]:
        blocks[i].mlp = MoEBlock(blocks[i].mlp, hidden, settings["experts"], settings["top_k"],
                                 settings["renormalize"], settings["aux_loss_coef"])
    setattr(model.config, CONFIG_KEY, dict(settings))
    return model


def moe_blocks(model: nn.Module) -> list[MoEBlock]:
    """All MoE blocks of ``model`` in layer order."""
    return [m for m in model.modules() if isinstance(m, MoEBlock)]


def collect_aux_loss(model: nn.Module) -> torch.Tensor | None:
    """``sum_layers coef * aux`` of the last forward pass (None for a dense model) — add to the LM loss."""
    losses = [b.aux_loss_coef * b.last_aux_loss for b in moe_blocks(model) if b.last_aux_loss is not None]
    return torch.stack(losses).sum() if losses else None


def _numel(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def param_counts(model: nn.Module) -> dict[str, int]:
    """``{"total", "active"}`` parameters; active keeps k of the E experts per MoE layer (routers active).

    Shared (tied) parameters are counted once, as ``model.parameters()`` yields them once.
    """
    total = _numel(model)
    inactive = sum((b.num_experts - b.top_k) * _numel(b.experts[0]) for b in moe_blocks(model))
    return {"total": total, "active": total - inactive}


# ----------------------------------------------------------------------------- has MoE FT changed it?
def expert_divergence(block: MoEBlock) -> float | None:
    """Mean relative distance between the experts of one MoE layer: over the expert pairs
    ``(i, j)``, ``||t_i - t_j|| / ((||t_i|| + ||t_j||) / 2)`` with ``t`` an expert's parameters
    flattened. 0 for freshly upcycled experts (copies of one FFN); None with one expert."""
    flat = [torch.cat([p.detach().float().reshape(-1) for p in e.parameters()]) for e in block.experts]
    if len(flat) < 2:
        return None
    dists = [float((a - b).norm() / ((a.norm() + b.norm()) / 2).clamp_min(1e-12))
             for i, a in enumerate(flat) for b in flat[i + 1:]]
    return sum(dists) / len(dists)


def expert_divergences(model: nn.Module) -> list[float | None]:
    """:func:`expert_divergence` of every MoE layer, in layer order (empty for a dense model)."""
    return [expert_divergence(b) for b in moe_blocks(model)]


def routing_entropy(shares) -> float:
    """Entropy (nats) of a distribution over the experts, e.g. the share of tokens routed to each
    (0: every token to one expert; ``log E``: an even split)."""
    total = float(sum(shares))
    ps = [float(x) / total for x in shares if x > 0] if total > 0 else []
    return -sum(p * math.log(p) for p in ps)
