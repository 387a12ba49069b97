"""Build the LLaVA-style VLM (vision tower + 2-layer GELU MLP projector + small LM).

``build`` makes the tiny/smoke profiles' models from ``transformers`` configs (no download);
``build_pretrained`` assembles the paper profile from published text and vision checkpoints.
Both give a ``transformers.LlavaForConditionalGeneration``.

Choices:

* Projector: LLaVA-1.5's ``Linear -> GELU -> Linear`` with biases (``projector_hidden_act="gelu"``,
  ``multimodal_projector_bias=True``); vision features from the last encoder layer
  (``vision_feature_layer=-1``, before SigLIP/CLIP's ``post_layernorm``).
* Select strategy: ``"full"`` for SigLIP (it has no CLS token), ``"default"`` for CLIP (drop the CLS,
  as LLaVA-1.5 does), so both towers give ``(image_size / patch)^2`` image tokens and the two
  vision ablations see the same number of visual tokens.
* Phi's tanh GELU (``gelu_new`` in Phi-2's config) runs as torch's fused ``gelu_pytorch_tanh``:
  the same function (tested), a cheaper tiny-Phi step on a CPU (``benchmarks/attention_bench.py``).
* SigLIP's attention-pooling head is dropped (``vision_use_head=False``): LLaVA never uses it.
* Processor: ``transformers.LlavaProcessor`` with the PIL-backend SigLIP/CLIP image processor
  (no torchvision needed). It expands each ``<image>`` to the right number of image tokens,
  resizes and normalises uint8 HxWx3 arrays or PIL images to float32 ``pixel_values``, carries the
  chat template (``apply_chat_template`` with ``return_assistant_tokens_mask``), is what TRL's
  vision collators expect, and saves/loads with ``save_pretrained``/``AutoProcessor``.
"""

from __future__ import annotations

SLMS = ("phi", "qwen", "stablelm")
VISIONS = ("siglip", "clip")
SIZE_KEYS = ("hidden", "layers", "heads", "intermediate", "image_size", "patch", "vision_hidden",
             "vision_layers", "vision_heads", "vision_intermediate", "max_positions")
SIGLIP_MEAN_STD = ([0.5, 0.5, 0.5], [0.5, 0.5, 0.5])
# Phi-2's activation is ``gelu_new``, 0.5 x (1 + tanh(sqrt(2/pi) (x + 0.044715 x^3))) in five
# elementwise ops; ``gelu_pytorch_tanh`` is the same function in torch's one fused kernel.
PHI_ACT = "gelu_pytorch_tanh"
CLIP_MEAN_STD = ([0.48145466, 0.4578275, 0.40821073], [0.26862954, 0.26130258, 0.27577711])


def _check(slm: str, vision: str, sizes: dict) -> None:
    """Raise one clear error for an unknown model family or a missing size."""
    if slm not in SLMS:
        raise ValueError(f"unknown slm {slm!r}; expected one of {SLMS}")
    if vision not in VISIONS:
        raise ValueError(f"unknown vision {vision!r}; expected one of {VISIONS}")
    missing = [k for k in SIZE_KEYS if k not in sizes]
    if missing:
        raise ValueError(f"model sizes lack {missing}")


def text_config(slm: str, sizes: dict, tokenizer):
    """The ``PhiConfig`` / ``Qwen2Config`` / ``StableLmConfig`` for ``sizes`` and ``tokenizer``."""
    from transformers import PhiConfig, Qwen2Config, StableLmConfig

    common = dict(
        vocab_size=len(tokenizer), hidden_size=sizes["hidden"], intermediate_size=sizes["intermediate"],
        num_hidden_layers=sizes["layers"], num_attention_heads=sizes["heads"],
        num_key_value_heads=sizes.get("kv_heads", sizes["heads"]),
        max_position_embeddings=sizes["max_positions"], tie_word_embeddings=False,
        pad_token_id=tokenizer.pad_token_id, bos_token_id=tokenizer.bos_token_id,
        eos_token_id=tokenizer.eos_token_id,
    )
    if slm == "phi":  # Phi's tanh GELU as one fused kernel: the same function
        common["hidden_act"] = PHI_ACT
    cls = {"phi": PhiConfig, "qwen": Qwen2Config, "stablelm": StableLmConfig}[slm]
    return cls(**common)


def vision_config(vision: str, sizes: dict):
    """The ``SiglipVisionConfig`` (no pooling head) or ``CLIPVisionConfig`` for ``sizes``."""
    from transformers import CLIPVisionConfig, SiglipVisionConfig

    common = dict(hidden_size=sizes["vision_hidden"], intermediate_size=sizes["vision_intermediate"],
                  num_hidden_layers=sizes["vision_layers"], num_attention_heads=sizes["vision_heads"],
                  image_size=sizes["image_size"], patch_size=sizes["patch"])
    if vision == "siglip":
        return SiglipVisionConfig(vision_use_head=False, **common)
    return CLIPVisionConfig(**common)


def family_of(vision_cfg) -> str:
    """``"siglip"`` or ``"clip"`` from a vision config's model type."""
    kind = vision_cfg.model_type
    if kind.startswith("siglip"):
        return "siglip"
    if kind.startswith("clip"):
        return "clip"
    raise ValueError(f"unsupported vision tower {kind!r}; expected SigLIP or CLIP")


def select_strategy(vision: str) -> str:
    """``"full"`` for SigLIP (no CLS), ``"default"`` (CLS dropped) for CLIP."""
    return "full" if vision == "siglip" else "default"


def num_image_tokens(vision_cfg, strategy: str) -> int:
    """Image tokens per image: ``(image/patch)^2``, +1 for CLIP's CLS with ``"full"``."""
    n = (vision_cfg.image_size // vision_cfg.patch_size) ** 2
    return n + 1 if family_of(vision_cfg) == "clip" and strategy == "full" else n


def llava_config(text_cfg, vision_cfg, image_token_id: int, strategy: str | None = None):
    """``LlavaConfig`` with LLaVA-1.5's projector and the select strategy of the tower."""
    from transformers import LlavaConfig

    strategy = strategy or select_strategy(family_of(vision_cfg))
    return LlavaConfig(
        vision_config=vision_cfg, text_config=text_cfg, image_token_id=image_token_id,
        projector_hidden_act="gelu", vision_feature_layer=-1,
        vision_feature_select_strategy=strategy, multimodal_projector_bias=True,
        image_seq_length=num_image_tokens(vision_cfg, strategy),
        tie_word_embeddings=bool(getattr(text_cfg, "tie_word_embeddings", False)),
    )


def _set_generation_ids(model, tokenizer) -> None:
    """Put the tokenizer's pad/bos/eos ids into the model's generation config."""
    gc = model.generation_config
    gc.pad_token_id, gc.bos_token_id, gc.eos_token_id = (
        tokenizer.pad_token_id, tokenizer.bos_token_id, tokenizer.eos_token_id)


def build(slm: str, vision: str, sizes: dict, tokenizer, seed: int = 0):
    """A freshly initialised ``LlavaForConditionalGeneration`` for ``(slm, vision)``; same seed, same weights."""
    import torch
    from transformers import LlavaForConditionalGeneration

    from .tokenizer import image_token_id

    _check(slm, vision, sizes)
    cfg = llava_config(text_config(slm, sizes, tokenizer), vision_config(vision, sizes),
                       image_token_id(tokenizer))
    torch.manual_seed(int(seed))
    model = LlavaForConditionalGeneration(cfg)
    _set_generation_ids(model, tokenizer)
    return model.eval()


def build_lm(slm: str, sizes: dict, tokenizer, seed: int = 0):
    """A freshly initialised causal LM of ``slm`` (``PhiForCausalLM`` / ``Qwen2ForCausalLM`` /
    ``StableLmForCausalLM``) of the profile's text sizes: what ``pretrain-lm`` trains."""
    import torch
    from transformers import AutoModelForCausalLM

    torch.manual_seed(int(seed))
    lm = AutoModelForCausalLM.from_config(text_config(slm, sizes, tokenizer))
    _set_generation_ids(lm, tokenizer)
    return lm


def load_lm_into(model, lm) -> None:
    """Put a causal LM's weights into a LLaVA model built for the same text config: the decoder
    strictly by its state dict, the head as a module (Phi's head has a bias, which the config then
    records for ``model.weights.load``, as in :func:`build_pretrained`)."""
    model.model.language_model.load_state_dict(lm.model.state_dict(), strict=True)
    if getattr(lm.lm_head, "bias", None) is not None:
        setattr(model.config, LM_HEAD_BIAS_KEY, True)
    model.lm_head = lm.lm_head


def image_processor(vision: str, image_size: int, mean=None, std=None):
    """A PIL-backend SigLIP (squash-resize) or CLIP (short-side resize + centre crop) image processor."""
    if vision == "siglip":
        from transformers.models.siglip.image_processing_pil_siglip import SiglipImageProcessorPil as cls
        dm, ds = SIGLIP_MEAN_STD
        kw = dict(size={"height": image_size, "width": image_size})
    else:
        from transformers.models.clip.image_processing_pil_clip import CLIPImageProcessorPil as cls
        dm, ds = CLIP_MEAN_STD
        kw = dict(size={"shortest_edge": image_size}, crop_size={"height": image_size, "width": image_size},
                  do_center_crop=True)
    return cls(image_mean=list(mean or dm), image_std=list(std or ds), **kw)


def make_processor(tokenizer, config, img_processor=None, mean=None, std=None):
    """The ``LlavaProcessor`` matching a model config (patch size, select strategy, CLS count)."""
    from transformers import LlavaProcessor

    vcfg = config.vision_config
    family = family_of(vcfg)
    ip = img_processor or image_processor(family, vcfg.image_size, mean, std)
    return LlavaProcessor(
        image_processor=ip, tokenizer=tokenizer, patch_size=vcfg.patch_size,
        vision_feature_select_strategy=config.vision_feature_select_strategy,
        num_additional_image_tokens=1 if family == "clip" else 0,
        chat_template=tokenizer.chat_template,
    )


def load_vision_tower(name_or_path: str, dtype=None):
    """A ``SiglipVisionModel`` / ``CLIPVisionModel`` from a vision-only or a full dual-encoder checkpoint."""
    from transformers import AutoConfig, CLIPVisionModel, SiglipVisionModel

    cfg = AutoConfig.from_pretrained(name_or_path)
    vcfg = getattr(cfg, "vision_config", None) or cfg
    cls = SiglipVisionModel if family_of(vcfg) == "siglip" else CLIPVisionModel
    tower = cls.from_pretrained(name_or_path, dtype=dtype, use_safetensors=True)
    if family_of(vcfg) == "siglip" and getattr(tower, "head", None) is not None:
        del tower.head  # attention-pooling head: unused by LLaVA
        tower.use_head = False
        tower.config.vision_use_head = False
    return tower


def _pretrained_image_processor(name_or_path: str, family: str, image_size: int):
    """The checkpoint's own image processor, or the family default when it ships none."""
    from transformers import AutoImageProcessor

    try:
        return AutoImageProcessor.from_pretrained(name_or_path)
    except (OSError, ValueError):
        return image_processor(family, image_size)


LM_HEAD_BIAS_KEY = "socialnav_lm_head_bias"


def apply_lm_head_bias(model) -> None:
    """Give the LLaVA shell's (bias-free) ``lm_head`` a bias when the config records one (Phi)."""
    import torch

    if getattr(model.config, LM_HEAD_BIAS_KEY, False) and model.lm_head.bias is None:
        old = model.lm_head
        model.lm_head = torch.nn.Linear(old.in_features, old.out_features, bias=True,
                                        device=old.weight.device, dtype=old.weight.dtype)


def _assemble(lm, tower, config, seed: int):
    """Put a causal LM and a vision tower into a LLaVA shell with a fresh projector (no copies)."""
    import torch
    from transformers import LlavaForConditionalGeneration
    from transformers.models.llava.modeling_llava import LlavaMultiModalProjector

    if getattr(lm.lm_head, "bias", None) is not None:  # phi-2's head has a bias: keep it
        setattr(config, LM_HEAD_BIAS_KEY, True)
    with torch.device("meta"):
        model = LlavaForConditionalGeneration(config)
    model.model.language_model = lm.model
    model.lm_head = lm.lm_head
    model.model.vision_tower = tower
    torch.manual_seed(int(seed))
    ref = next(lm.parameters())
    model.model.multi_modal_projector = LlavaMultiModalProjector(config).to(ref.device, ref.dtype)
    meta = [n for n, p in model.named_parameters() if p.is_meta]
    if meta:
        raise RuntimeError(f"parameters left uninitialised while assembling LLaVA: {meta[:5]}")
    return model


WEIGHTS_DTYPE = "float32"  # the precision policy: fp32 master weights, bf16 autocast on a GPU


def build_pretrained(slm_name_or_path: str, vision_name_or_path: str, seed: int = 0,
                     dtype: str = WEIGHTS_DTYPE):
    """Paper profile: LLaVA from a causal-LM checkpoint and a SigLIP/CLIP checkpoint -> ``(model, processor)``.

    ``dtype``: the weights' dtype, fp32 by default whatever the checkpoint holds (Phi-2 ships
    fp16, Qwen1.5 bf16): the trainers keep fp32 master weights and AdamW state and compute
    under bf16 autocast on a GPU (``train/trainer.py: precision_kwargs``); ``model.io`` keeps
    the dtype across save and load.

    The LM keeps its own tokenizer; ``<image>`` (and a pad token, and the chat template if it has
    none with ``{% generation %}``) are added and the embeddings resized. The projector is new
    (seeded); Step I (alignment) trains it.
    """
    from transformers import AutoModelForCausalLM, AutoTokenizer

    from .tokenizer import ensure_image_token, image_token_id

    tokenizer = AutoTokenizer.from_pretrained(slm_name_or_path)
    ensure_image_token(tokenizer)
    lm = AutoModelForCausalLM.from_pretrained(slm_name_or_path, dtype=dtype, use_safetensors=True)
    tower = load_vision_tower(vision_name_or_path, dtype=dtype)
    config = llava_config(lm.config, tower.config, image_token_id(tokenizer))
    model = _assemble(lm, tower, config, seed)
    if len(tokenizer) != model.get_input_embeddings().weight.shape[0]:
        model.resize_token_embeddings(len(tokenizer), mean_resizing=False)
    _set_generation_ids(model, tokenizer)
    family = family_of(tower.config)
    ip = _pretrained_image_processor(vision_name_or_path, family, tower.config.image_size)
    return model.eval(), make_processor(tokenizer, model.config, img_processor=ip)
