"""The tiny vision towers (SigLIP / CLIP) of the smoke/tiny profiles and their image preprocessing.

:data:`IMAGE_MEAN_STD` / :func:`normalize_images` are the one image preprocessing the VLM must
share with the tower's pretraining; :func:`build_tower`, :func:`load_tower`,
:func:`pooled_embedding` and :func:`tower_features` (frozen features for the linear probe).

"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn

from socialnav_moe.settings import VisionSizes

VISIONS = ("siglip", "clip")

# The image normalisation of each encoder family: uint8 -> [0, 1] -> (x - mean) / std.
# SigLIP's processor uses 0.5/0.5 (pixels in [-1, 1]); CLIP's the OpenAI dataset constants.
IMAGE_MEAN_STD: dict[str, tuple[tuple[float, float, float], tuple[float, float, float]]] = {
    "siglip": ((0.5, 0.5, 0.5), (0.5, 0.5, 0.5)),
    "clip": ((0.48145466, 0.4578275, 0.40821073), (0.26862954, 0.26130258, 0.27577711)),
}


# ----------------------------------------------------------------------------- images
def normalize_images(images, vision: str) -> torch.Tensor:
    """uint8 images ``N x H x W x 3`` (numpy or torch) -> float32 ``N x 3 x H x W`` pixel
    values, normalised with ``IMAGE_MEAN_STD[vision]``. The VLM's image processor uses this."""
    mean, std = IMAGE_MEAN_STD[vision]
    x = torch.as_tensor(np.ascontiguousarray(images) if isinstance(images, np.ndarray) else images)
    if x.dtype != torch.uint8 or x.ndim != 4 or x.shape[-1] != 3:
        raise ValueError(f"expected uint8 N x H x W x 3 images, got {tuple(x.shape)} {x.dtype}")
    x = x.permute(0, 3, 1, 2).to(torch.float32).div_(255.0)
    m = torch.tensor(mean, dtype=torch.float32).view(1, 3, 1, 1)
    s = torch.tensor(std, dtype=torch.float32).view(1, 3, 1, 1)
    return (x - m) / s


# ----------------------------------------------------------------------------- tower
def tower_config(vision: str, vcfg: VisionSizes):
    """transformers vision config of the tiny tower from the profile's ``model.vision``."""
    from transformers import CLIPVisionConfig, SiglipVisionConfig

    kw = dict(hidden_size=vcfg.hidden, intermediate_size=vcfg.intermediate,
              num_hidden_layers=vcfg.layers, num_attention_heads=vcfg.heads,
              num_channels=3, image_size=vcfg.image_size, patch_size=vcfg.patch)
    if vision == "siglip":
        return SiglipVisionConfig(**kw)
    if vision == "clip":
        return CLIPVisionConfig(projection_dim=vcfg.hidden, **kw)
    raise ValueError(f"unknown vision tower {vision!r}; expected one of {VISIONS}")


def _tower_class(vision: str):
    from transformers import CLIPVisionModel, SiglipVisionModel

    return {"siglip": SiglipVisionModel, "clip": CLIPVisionModel}[vision]


def sincos_2d(grid: int, dim: int) -> torch.Tensor:
    """``[grid * grid, dim]`` fixed 2-D sine-cosine position embeddings, row-major patches (MAE,
    He et al. 2022): the first half of the channels encode the patch's row, the second half its
    column, each as ``sin`` then ``cos`` of the position times ``dim/4`` frequencies
    ``1 / 10000 ** (k / (dim/4))``."""
    if dim % 4:
        raise ValueError(f"2-D sine-cosine embeddings need a width divisible by 4, got {dim}")
    freq = 1.0 / 10000 ** (torch.arange(dim // 4, dtype=torch.float64) / (dim // 4))
    pos = torch.arange(grid, dtype=torch.float64)[:, None] * freq             # grid x dim/4
    one = torch.cat([pos.sin(), pos.cos()], dim=1)                          # grid x dim/2
    rows = one[:, None, :].expand(grid, grid, dim // 2)
    cols = one[None, :, :].expand(grid, grid, dim // 2)
    return torch.cat([rows, cols], dim=-1).reshape(grid * grid, dim).to(torch.float32)


def build_tower(vision: str, vcfg: VisionSizes, seed: int) -> nn.Module:
    """A freshly initialised tower; the same ``seed`` gives the same weights.

    The (learnable) position embeddings start from :func:`sincos_2d` instead of small random
    values (CLIP's CLS position from zero): a tiny tower pretrained for minutes otherwise keeps
    so little of where each patch lies that one patch feature tells the left half of the image
    from the right only about 70% of the time, and the VLM cannot say on which side a person is.
    """
    torch.manual_seed(seed)
    tower = _tower_class(vision)(tower_config(vision, vcfg))
    emb = tower.get_submodule("embeddings").position_embedding.weight
    grid = vcfg.image_size // vcfg.patch
    with torch.no_grad():
        emb.zero_()
        emb[-grid * grid:] = sincos_2d(grid, emb.shape[1])
    return tower


def load_tower(path: str | Path, vision: str) -> nn.Module:
    """Load a saved tower folder (``<out>/tower``) in eval mode."""
    return _tower_class(vision).from_pretrained(str(path), use_safetensors=True).eval()


def pooled_embedding(tower: nn.Module, pixel_values: torch.Tensor) -> torch.Tensor:
    """The tower's pooled image vector: SigLIP's attention-pooling head / CLIP's normed CLS."""
    return tower(pixel_values=pixel_values).pooler_output


@torch.no_grad()
def tower_features(tower: nn.Module, images: np.ndarray, vision: str, *,
                   kind: str = "pooled", layer: int | None = None,
                   batch_size: int = 256) -> torch.Tensor:
    """Frozen features of uint8 ``N x H x W x 3`` images: ``"pooled"`` (pooler_output),
    ``"mean"`` (mean of the last hidden state over tokens) or ``"tokens"`` (every token,
    flattened). ``layer`` picks ``hidden_states[layer]`` instead of the last hidden state: a
    LLaVA projector reads ``hidden_states[vision_feature_layer]``, which for SigLIP is before
    its post-layernorm, so ``kind="tokens", layer=-1`` is exactly what the projector is fed."""
    if kind not in ("pooled", "mean", "tokens"):
        raise ValueError(f"unknown feature kind {kind!r}")
    was_training = tower.training
    tower.eval()
    out = []
    for i in range(0, len(images), batch_size):
        o = tower(pixel_values=normalize_images(images[i:i + batch_size], vision),
                  output_hidden_states=layer is not None)
        hidden = o.last_hidden_state if layer is None else o.hidden_states[layer]
        if kind == "pooled":
            out.append(o.pooler_output)
        elif kind == "mean":
            out.append(hidden.mean(dim=1))
        else:
            out.append(hidden.flatten(1))
    tower.train(was_training)
    return torch.cat(out).to(torch.float32)
