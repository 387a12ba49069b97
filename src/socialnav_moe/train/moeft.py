"""``python -m socialnav_moe moeft``: MoE fine-tuning (paper Sec. III-D; MoE-LLaVA stage III).

Loads the RFT-enhanced (or SFT) model (``--init``), upcycles it (:func:`socialnav_moe.model.moe.upcycle`:
``--experts E`` copies of the FFN in alternating decoder layers 0, 2, 4, ..., a linear router,
top-``--top-k`` routing, eq. 11-12, renormalisation from ``train.moeft.renormalize``), and trains
the experts and routers only: every other parameter (vision tower, projector, attention, norms,
embeddings, dense FFNs, LM head) is frozen and stays bitwise unchanged, as in MoE-LLaVA's stage
III. Multi-turn dialogues (single-turn samples with ``--turns single``); the loss is the
assistant-token loss plus ``aux_loss_coef`` times the load-balancing loss summed over MoE layers.
``E=1`` is the dense model with a trivial router (weight 1), fine-tuned in its alternating FFNs.

Output: the model directory ``OUT``; ``model.load(OUT)`` rebuilds the MoE layers and gives
identical logits.
"""

from __future__ import annotations

import dataclasses
import sys

from socialnav_moe.data.records import load_split
from socialnav_moe.errors import InputError
from socialnav_moe.train.rows import dialogue_rows


def set_trainable(model) -> int:
    """Freeze everything but the MoE blocks (experts + routers); return their parameter count."""
    from socialnav_moe.model.moe import moe_blocks
    from socialnav_moe.train.common import freeze, unfreeze

    freeze(model)
    blocks = moe_blocks(model)
    for b in blocks:
        unfreeze(b)
    return sum(p.numel() for b in blocks for p in b.parameters())


def main(args, ctx) -> int:
    from socialnav_moe.model.moe import param_counts, upcycle
    from socialnav_moe.model.weights import load
    from socialnav_moe.train import common

    job = common.start_job(args, ctx, "moeft")
    stage = job.stage_settings()
    seed = job.seed
    if not 1 <= args.top_k <= args.experts:
        raise InputError(ctx.config_file, f"--top-k {args.top_k} must be in 1..--experts {args.experts}")
    model, processor = load(args.init)
    upcycle(model, experts=args.experts, top_k=args.top_k, renormalize=stage.renormalize,
            layers="alternate", seed=seed, aux_loss_coef=stage.aux_loss_coef)
    set_trainable(model)
    counts = {**common.trainable_counts(model), **{f"params_{k}": v for k, v in param_counts(model).items()}}
    job.timer.mark("start")
    records = load_split(args.data, "train", job.settings.action_regex)
    rows = dialogue_rows(records, f"{args.data}/images", args.turns)
    job.timer.mark("data")
    params = {"recipe": args.recipe, "stage": dataclasses.asdict(stage), "turns": args.turns,
              "experts": args.experts, "top_k": args.top_k,
              "seed": seed, "records": len(records), "samples": len(rows), "threads": job.threads,
              **counts, "inputs": {"init": args.init, "data": args.data}}
    losses, times = job.train_and_save(model, processor, rows, stage, params, recipe=args.recipe,
                                       out=args.out, inputs=[args.init, args.data],
                                       max_steps=args.max_steps)
    print(f"moeft e{args.experts}k{args.top_k}: {len(rows)} samples, {len(losses)} steps, loss "
          f"{losses[0][1]:.3f} -> {losses[-1][1]:.3f}, {counts['trainable']} trainable of "
          f"{counts['params_total']} ({counts['params_active']} active); {times['total']:.0f}s "
          f"-> {args.out}", file=sys.stderr)
    return 0
