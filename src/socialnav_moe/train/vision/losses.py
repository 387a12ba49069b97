"""The two published image-text pretraining objectives of the paper's vision encoders.

Both take a batch of ``n`` image embeddings and the ``n`` embeddings of their captions (row
``i`` of one matches row ``i`` of the other), L2-normalise them, and score every image against
every caption of the batch. They are small pure functions of tensors: the learnable scalars
(temperature, bias, logit scale) are passed in, and owned by the training module.
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

SIGLIP_INIT_T_PRIME = math.log(10.0)   # t = exp(t') starts at 10 (Zhai et al. 2023, Sec. 3.2)
SIGLIP_INIT_BIAS = -10.0               # b starts at -10, against the n-1 negatives per row
CLIP_INIT_LOGIT_SCALE = math.log(1 / 0.07)   # Radford et al. 2021, Sec. 2.5
CLIP_MAX_LOGIT_SCALE = math.log(100.0)       # "clipped to prevent scaling the logits by more
                                             # than 100" (ibid.)


def _normalise(x: torch.Tensor) -> torch.Tensor:
    return F.normalize(x, dim=-1)


def siglip_sigmoid_loss(img_emb: torch.Tensor, txt_emb: torch.Tensor,
                        t_prime: torch.Tensor, bias: torch.Tensor) -> torch.Tensor:
    """SigLIP pairwise sigmoid loss (Zhai et al., "Sigmoid Loss for Language Image
    Pre-Training", ICCV 2023, Eq. 1 and Algorithm 1).

    With x_i, y_j the L2-normalised image and text embeddings, t = exp(t') and bias b::

        L = -1/|B| * sum_i sum_j log sigmoid( z_ij * (t * x_i . y_j + b) )

    where z_ij = +1 for the matching pair (i == j) and -1 otherwise. Every pair is an
    independent binary classification; the sum over all n^2 pairs is divided by the batch
    size n (not by n^2), as in the paper's Algorithm 1.
    """
    x, y = _normalise(img_emb), _normalise(txt_emb)
    n = x.shape[0]
    logits = t_prime.exp() * (x @ y.t()) + bias
    labels = 2.0 * torch.eye(n, dtype=logits.dtype, device=logits.device) - 1.0
    return -F.logsigmoid(labels * logits).sum() / n


def clip_infonce_loss(img_emb: torch.Tensor, txt_emb: torch.Tensor,
                      logit_scale: torch.Tensor) -> torch.Tensor:
    """CLIP symmetric InfoNCE loss (Radford et al., "Learning Transferable Visual Models From
    Natural Language Supervision", ICML 2021, Fig. 3 pseudocode).

    With x_i, y_j the L2-normalised embeddings and s = exp(logit_scale), the logits are
    ``s * x_i . y_j``; the loss is the mean of the cross entropy over captions for each image
    (rows, target i) and over images for each caption (columns, target j)::

        L = ( CE(logits, arange(n)) + CE(logits^T, arange(n)) ) / 2

    each CE averaged over the batch. Clamping the scale at log(100) is the caller's job.
    """
    x, y = _normalise(img_emb), _normalise(txt_emb)
    logits = logit_scale.exp() * (x @ y.t())
    target = torch.arange(x.shape[0], device=logits.device)
    return 0.5 * (F.cross_entropy(logits, target) + F.cross_entropy(logits.t(), target))
