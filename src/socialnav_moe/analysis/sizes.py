"""``python -m socialnav_moe sizes``: parameters and training memory of the paper's VLMs, from
their published configs alone (no weights, no download).

Each distinct architecture of the config's recipes (SLM, vision tower, frozen or trained tower,
experts and top-k) is built on PyTorch's meta device the way the stages build it: LLaVA-1.5's
projector (:func:`socialnav_moe.model.build.llava_config`), SigLIP's pooling head dropped, the
MoE blocks of :func:`socialnav_moe.model.moe.upcycle`; each stage's own ``set_trainable`` then
marks what that stage trains. Configs come from a local checkpoint folder when one is at the
configured path, else from the package's transcription ``paper_configs.yaml``.

The memory per stage is an **estimate** of the model state alone, under today's precision
(fp32 weights, bf16 autocast, AdamW): 4 bytes per parameter for the weights, 4 + 8 more per
trainable parameter for its gradient and AdamW's two moments, and for RFT a frozen reference
copy of the policy (4 bytes a parameter; GRPO/GSPO's KL and DPO need it). Activations, the KV
cache of RFT's generation and the CUDA context come on top and are not counted.

The GPU time per stage is an **estimate** too (:func:`gpu_hours`), from the paper's settings
(Sec. IV-A: LLaVA-558K for one epoch, 265 training images twice (augmented) for 20 SFT and
20 MoEFT epochs, 3 RFT epochs with groups of 8) and the assumptions of :data:`ASSUMED`: a
training token costs 6 FLOPs per language-model and projector parameter it passes (8 with
gradient checkpointing: one more forward) and 2 per tower parameter (a frozen tower only runs
forward), at a share ``mfu`` of the card's bf16 peak; RFT also decodes its G samples per prompt,
one step per token, each step reading every weight once (4 bytes a parameter) at the card's
memory bandwidth.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import yaml

from socialnav_moe.errors import InputError

BYTES_WEIGHT, BYTES_GRAD, BYTES_ADAM = 4, 4, 8
GB = 1e9
PAPER_TOTAL_B = 5.74      # Table I: SocialNav-MoE (Phi-2, SigLIP, 4 experts, top-1)

# What the time estimate assumes (none of it measured): one H100 SXM (bf16 dense peak, memory
# bandwidth), the share of the peak a training step reaches, and the text tokens of a sample.
ASSUMED = {"gpu": "H100 SXM", "peak_flops": 989e12, "bandwidth_bytes_s": 3.35e12, "mfu": 0.4,
           "caption_tokens": 64, "dialogue_tokens": 512, "completion_tokens": 128,
           "llava_558k_samples": 558_128, "snei_train_images": 265}


@dataclass(frozen=True)
class Arch:
    """One architecture the recipes train: what fixes its size and what each stage trains."""

    slm: str
    vision: str
    vision_frozen: bool
    experts: int
    top_k: int


def published_config(name: str):
    """The transformers config of checkpoint ``name``: its folder's ``config.json`` when ``name``
    is a local folder, else the transcription in ``paper_configs.yaml`` (vision towers: the
    vision half only)."""
    from transformers import AutoConfig

    if Path(name, "config.json").is_file():
        cfg = AutoConfig.from_pretrained(name)
        return getattr(cfg, "vision_config", None) or cfg
    table = yaml.safe_load(resources.files("socialnav_moe").joinpath("paper_configs.yaml")
                           .read_text(encoding="utf-8"))
    if name not in table:
        raise InputError("paper_configs.yaml", f"no published config for checkpoint {name!r} "
                         f"(known: {', '.join(table)})")
    fields = dict(table[name])
    return AutoConfig.for_model(fields.pop("model_type"), **fields)


def meta_model(slm_cfg, vision_cfg, moe: tuple[int, int] | None = None, device: str = "meta"):
    """The VLM of these configs on the meta device (no memory, and no weight initialisation, which
    on meta tensors only costs time; ``device="cpu"``: initialised weights), upcycled to
    ``moe = (experts, top_k)``."""
    import torch
    from transformers import LlavaForConditionalGeneration
    from transformers.initialization import no_init_weights

    from socialnav_moe.model.build import llava_config
    from socialnav_moe.model.moe import upcycle

    if getattr(vision_cfg, "model_type", "") == "siglip_vision_model":
        vision_cfg.vision_use_head = False          # LLaVA never uses SigLIP's pooling head
    cfg = llava_config(slm_cfg, vision_cfg, image_token_id=slm_cfg.vocab_size - 1)
    with torch.device(device), (no_init_weights() if device == "meta" else contextlib.nullcontext()):
        model = LlavaForConditionalGeneration(cfg)
        if moe is not None:
            upcycle(model, experts=moe[0], top_k=moe[1])
    return model


def _trainable(model) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def memory_gb(total: int, trainable: int, reference: bool = False) -> float:
    """Estimated GB of model state for one stage (module docstring: weights, gradients, AdamW's
    two moments, and a frozen reference copy for RFT)."""
    state = total * BYTES_WEIGHT + trainable * (BYTES_GRAD + BYTES_ADAM)
    return (state + (total * BYTES_WEIGHT if reference else 0)) / GB


def image_tokens(vision_cfg) -> int:
    """Patch tokens a LLaVA-style VLM feeds the language model per image (CLIP's CLS dropped)."""
    return (vision_cfg.image_size // vision_cfg.patch_size) ** 2


def gpu_hours(lm_params: int, tower_params: int, n_image: int, stages, a: dict = ASSUMED) -> dict:
    """Estimated GPU hours per stage on one card of ``a`` (module docstring). ``stages``: the
    paper profile's typed settings of align, sft, rft, moeft (epochs, gradient checkpointing,
    group size); ``lm_params``: the active language-model and projector parameters."""
    def train_flops(tokens: float, image: float, checkpointing: bool) -> float:
        return (8 if checkpointing else 6) * lm_params * tokens + 2 * tower_params * image

    speed = a["peak_flops"] * a["mfu"]
    sft_samples = 2 * a["snei_train_images"]
    out = {}
    for name, samples, text in (("align", a["llava_558k_samples"], a["caption_tokens"]),
                                ("sft", sft_samples, a["dialogue_tokens"]),
                                ("moeft", sft_samples, a["dialogue_tokens"])):
        st = stages[name]
        n = samples * st.epochs
        out[name] = train_flops(n * (n_image + text), n * n_image, st.gradient_checkpointing) / speed
    rft = stages["rft"]
    prompts = sft_samples * rft.epochs
    completions = prompts * rft.grpo.num_generations
    update = train_flops(completions * (n_image + a["dialogue_tokens"]), completions * n_image,
                         rft.gradient_checkpointing) / speed
    step = (lm_params + tower_params) * BYTES_WEIGHT / a["bandwidth_bytes_s"]
    out["rft"] = update + prompts * a["completion_tokens"] * step   # G samples decoded together
    return {k: round(v / 3600, 2) for k, v in out.items()}


def architectures(study) -> list[Arch]:
    """Every distinct architecture of the study's recipes (a ``plan.Study``), the final recipe's first."""
    recipes = [study.final, *study.recipes]
    archs = [Arch(r.slm, r.vision, r.vision_frozen, r.experts, r.top_k) for r in recipes]
    return list(dict.fromkeys(archs))


def sizes(arch: Arch, checkpoints: dict) -> dict:
    """Total and active parameters of ``arch``, what each stage trains (by the stages' own
    ``set_trainable``; paper profile: Step I trains the projector only) and the estimated GB of
    model state per stage. Step I, SFT and RFT train the dense model, MoEFT the upcycled one."""
    from socialnav_moe.model.moe import param_counts
    from socialnav_moe.train import align, moeft, sft

    slm, vision = (published_config(checkpoints[name]) for name in (arch.slm, arch.vision))
    dense = meta_model(slm, vision)
    total = param_counts(dense)["total"]
    align.set_trainable(dense, train_lm=False)
    trainable = {"align": _trainable(dense)}
    sft.set_trainable(dense, arch.vision_frozen)
    trainable["sft"] = trainable["rft"] = _trainable(dense)     # RFT trains what SFT trains
    moe = meta_model(slm, vision, (arch.experts, arch.top_k))
    counts = param_counts(moe)
    moeft.set_trainable(moe)
    trainable["moeft"] = _trainable(moe)
    memory = {"align": memory_gb(total, trainable["align"]),
              "sft": memory_gb(total, trainable["sft"]),
              "rft": memory_gb(total, trainable["rft"], reference=True),
              "moeft": memory_gb(counts["total"], trainable["moeft"])}
    tower = sum(p.numel() for p in dense.model.vision_tower.parameters())
    return {**arch.__dict__, "params_dense": total, "params_total": counts["total"],
            "params_active": counts["active"], "trainable": trainable,
            "memory_gb_estimate": {k: round(v, 1) for k, v in memory.items()},
            "image_tokens": image_tokens(vision), "tower_params": tower}


def main(args, ctx) -> int:
    checkpoints = ctx.settings.model.checkpoints
    if not checkpoints:
        raise InputError(ctx.config_file, f"profile {ctx.profile!r} names no checkpoints "
                         "(sizes reads the paper profile's model.checkpoints)",
                         record=f"profiles.{ctx.profile}.model")
    rows = [sizes(a, checkpoints) for a in architectures(ctx.study)]
    print(f"{'slm':9s} {'vision':7s} {'tower':7s} {'E/k':5s} {'total':>7s} {'active':>7s}   "
          "GB (estimate: weights + grads + AdamW; no activations) align / sft / rft / moeft")
    for r in rows:
        gb = r["memory_gb_estimate"]
        print(f"{r['slm']:9s} {r['vision']:7s} {'frozen' if r['vision_frozen'] else 'trained':7s} "
              f"{r['experts']}/{r['top_k']:<3d} {r['params_total'] / 1e9:6.2f}B {r['params_active'] / 1e9:6.2f}B"
              f"   {' / '.join(f'{gb[k]:.1f}' for k in ('align', 'sft', 'rft', 'moeft'))}")
    final = rows[0]
    print(f"final recipe: {final['params_total'] / 1e9:.2f} B parameters (the paper: "
          f"{PAPER_TOTAL_B} B; SigLIP's pooling head, which LLaVA drops, is most of the gap)")
    st = ctx.settings
    hours = gpu_hours(final["params_active"] - final["tower_params"], final["tower_params"],
                      final["image_tokens"], {"align": st.align, "sft": st.sft, "rft": st.rft,
                                              "moeft": st.moeft})
    final["gpu_hours_estimate"] = hours
    print(f"final recipe, GPU hours on one {ASSUMED['gpu']} (estimate: {ASSUMED['mfu']:.0%} of the "
          f"bf16 peak, {final['image_tokens']} image tokens, {ASSUMED['dialogue_tokens']} text tokens a "
          f"dialogue): " + ", ".join(f"{k} {v:.2f}" for k, v in hours.items()))
    if args.out:
        from socialnav_moe.io import write_json
        write_json(args.out, {"profile": ctx.profile, "paper_total_b": PAPER_TOTAL_B,
                              "assumed": ASSUMED, "architectures": rows})
    return 0

