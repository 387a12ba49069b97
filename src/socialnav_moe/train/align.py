"""``python -m socialnav_moe align``: Step I, image-text alignment (paper eq. 1).

Captioning objective on the image/caption pairs of the pretraining corpus: the user turn is the
image and a short instruction ("Describe the scene."), the assistant turn the caption, and the
loss ``-sum log pi(T_q | V_p)`` covers the caption tokens (and their ``</s>``) only.

What is trained (``profiles.<p>.train.align``):

* the vision tower is frozen (as in LLaVA stage 1 and the paper), unless ``train_tower: true``
  (tiny: a tower pretrained here for minutes is no SigLIP; Step I's 20,000 dense captions then
  train it too, as ``train_lm`` does the language model);
* the projector is trained;
* the language model is trained when ``train_lm: true``. The smoke/tiny language models are
  built here from configs and have no pretraining of their own, so they learn the language of
  the scenes in this step (``train_lm: true``); the paper profile's published LMs stay frozen
  (``train_lm: false``, LLaVA stage 1).

Model: smoke/tiny build ``<slm>-<vision>`` from the profile's sizes with the stage's
tokenizer (``--tokenizer``), load the pretrained tower (``--tower``, the ``pretrain-vision``
output folder or its ``tower/``) into ``model.model.vision_tower`` with strict key checking and,
with ``--lm`` (the ``pretrain-lm`` output), the pretrained language model and its head;
the processor normalises images with the constants the tower was pretrained with. The paper
profile assembles the published checkpoints (``build_pretrained``, names from
``profiles.paper.model.checkpoints``); ``--tower``/``--tokenizer`` are then not used.

Output: ``OUT`` is a model directory (``model.save``; ``model.load(OUT)`` restores it).
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path

from socialnav_moe import config
from socialnav_moe.errors import InputError
from socialnav_moe.settings import ModelSettings
from socialnav_moe.train.rows import caption_rows

# Tower config fields the VLM's vision config must share with the pretrained tower.
TOWER_FIELDS = ("hidden_size", "intermediate_size", "num_hidden_layers", "num_attention_heads",
                "image_size", "patch_size", "num_channels", "hidden_act", "layer_norm_eps")


def tower_dir(path: str | Path) -> Path:
    """``PATH/tower`` if it exists (a ``pretrain-vision`` output folder), else ``PATH``."""
    path = Path(path)
    if (path / "tower" / "config.json").is_file():
        return path / "tower"
    if (path / "config.json").is_file():
        return path
    raise InputError(path, "no pretrained tower (expected tower/config.json or config.json)")


def load_tower_into(model, path: str | Path) -> None:
    """Copy a saved SigLIP/CLIP tower into ``model.model.vision_tower`` (strict, same config)."""
    from socialnav_moe.model.build import family_of, load_vision_tower

    path = tower_dir(path)
    tower = load_vision_tower(str(path))
    want, got = model.config.vision_config, tower.config
    if family_of(want) != family_of(got):
        raise InputError(path, f"tower is {family_of(got)}, the model expects {family_of(want)}")
    diff = [f"{k}: tower {getattr(got, k, None)!r} vs model {getattr(want, k, None)!r}"
            for k in TOWER_FIELDS if getattr(got, k, None) != getattr(want, k, None)]
    if diff:
        raise InputError(path, "pretrained tower does not match the profile's vision sizes: "
                         + "; ".join(diff))
    state = tower.state_dict()
    result = model.model.vision_tower.load_state_dict(state, strict=True)
    if result.missing_keys or result.unexpected_keys:  # pragma: no cover - strict raises first
        raise InputError(path, f"tower keys differ: {result}")


def build_tiny(settings: ModelSettings, slm: str, vision: str, tokenizer_dir: str | Path,
               tower: str | Path | None, seed: int, lm: str | Path | None = None):
    """``(model, processor)`` of a smoke/tiny profile, the pretrained tower and language model
    loaded when given."""
    from transformers import AutoTokenizer

    from socialnav_moe.model.build import build, make_processor
    from socialnav_moe.train.common import image_mean_std

    tok_dir = Path(tokenizer_dir)
    if not (tok_dir / "tokenizer.json").is_file() and not (tok_dir / "tokenizer_config.json").is_file():
        raise InputError(tok_dir, "no tokenizer (run the tokenizer stage first)")
    tokenizer = AutoTokenizer.from_pretrained(str(tok_dir))
    model = build(slm, vision, settings.sizes(), tokenizer, seed=seed)
    if tower is not None:
        load_tower_into(model, tower)
    if lm is not None:
        from socialnav_moe.model.build import load_lm_into
        from socialnav_moe.train.lm_pretrain import load_lm

        pretrained = load_lm(lm)
        if pretrained.config.model_type != model.config.text_config.model_type:
            raise InputError(lm, f"language model is {pretrained.config.model_type}, "
                             f"the model expects {model.config.text_config.model_type}")
        try:
            load_lm_into(model, pretrained)
        except RuntimeError as exc:
            raise InputError(lm, f"language model does not match the profile's text sizes: "
                             f"{str(exc).splitlines()[0]}") from None
    mean, std = image_mean_std(vision)
    return model, make_processor(tokenizer, model.config, mean=mean, std=std)


def build_paper(settings: ModelSettings, slm: str, vision: str, seed: int):
    from socialnav_moe.model.build import build_pretrained

    names = settings.checkpoints
    return build_pretrained(names[slm], names[vision], seed=seed)


def set_trainable(model, train_lm: bool, train_tower: bool = False) -> None:
    """Projector trained; language model (and its head) trained iff ``train_lm``, vision tower
    iff ``train_tower`` (else frozen)."""
    from socialnav_moe.train.common import freeze, unfreeze

    freeze(model)
    unfreeze(model.model.multi_modal_projector)
    if train_lm:
        unfreeze(model.model.language_model)
        unfreeze(model.lm_head)
    if train_tower:
        unfreeze(model.model.vision_tower)


def main(args, ctx) -> int:
    from socialnav_moe.train import common

    job = common.start_job(args, ctx, "align")
    profile, seed, model_settings = job.profile, job.seed, job.settings.model
    stage = job.stage_settings()
    tiny = model_settings.text is not None
    if tiny and (args.tokenizer is None or args.tower is None):
        raise InputError(ctx.config_file, f"profile {profile!r} builds its models here: align needs "
                         "--tokenizer and --tower")
    if tiny:
        model, processor = build_tiny(model_settings, args.slm, args.vision, args.tokenizer, args.tower, seed,
                                      getattr(args, "lm", None))
    else:
        model, processor = build_paper(model_settings, args.slm, args.vision, seed)
    set_trainable(model, stage.train_lm, stage.train_tower)
    counts = common.trainable_counts(model)
    job.timer.mark("start")
    rows = caption_rows(args.corpus, stage.max_samples, stage.caption_source)
    job.timer.mark("data")
    params = {"stage": dataclasses.asdict(stage), "slm": args.slm, "vision": args.vision, "seed": seed,
              "samples": len(rows), "threads": job.threads, **counts,
              "inputs": {"tower": args.tower, "tokenizer": args.tokenizer, "lm": getattr(args, "lm", None),
                         "corpus": args.corpus}}
    losses, times = job.train_and_save(model, processor, rows, stage, params,
                                       recipe=config.backbone(args.slm, args.vision), out=args.out,
                                       inputs=[p for p in params["inputs"].values() if p],
                                       max_steps=args.max_steps)
    first, last = (losses[0][1], losses[-1][1]) if losses else (float("nan"), float("nan"))
    print(f"align {args.slm}-{args.vision}: {len(rows)} captions, {len(losses)} steps, loss "
          f"{first:.3f} -> {last:.3f}, {counts['trainable']}/{counts['parameters']} trainable; "
          f"{times['total']:.0f}s -> {args.out}", file=sys.stderr)
    return 0
