"""``python -m socialnav_moe sft``: Step II, supervised fine-tuning on the SNEI(-like) dialogues.

Starts from the alignment model (``--init``, a model directory), trains on ``DATA/train.jsonl``
with TRL's ``SFTTrainer``, the loss on the assistant answers only:

* ``--turns multi``: each dialogue is one sample (the image, then all five question/answer
  pairs; every answer is supervised in the context of the ground-truth history), the paper's
  multi-turn context ``alpha_t``;
* ``--turns single``: each question/answer pair is its own sample with the image and no history.

The projector and the language model are always trained; the vision tower is frozen with
``--vision-frozen true`` (bitwise unchanged) and trained with ``false``. Hyper-parameters:
``profiles.<p>.train.sft``. Output: the model directory ``OUT``.
"""

from __future__ import annotations

import dataclasses
import sys

from socialnav_moe.data.records import load_split
from socialnav_moe.train.rows import dialogue_rows


def set_trainable(model, vision_frozen: bool) -> None:
    from socialnav_moe.train.common import freeze, unfreeze

    unfreeze(model)
    if vision_frozen:
        freeze(model.model.vision_tower)


def main(args, ctx) -> int:
    from socialnav_moe.model.weights import load
    from socialnav_moe.train import common

    job = common.start_job(args, ctx, "sft")
    stage = job.stage_settings()
    frozen = common.parse_bool(args.vision_frozen)
    model, processor = load(args.init)
    set_trainable(model, frozen)
    counts = common.trainable_counts(model)
    job.timer.mark("start")
    records = load_split(args.data, "train", job.settings.action_regex)
    rows = dialogue_rows(records, f"{args.data}/images", args.turns)
    job.timer.mark("data")
    params = {"recipe": args.recipe, "stage": dataclasses.asdict(stage), "turns": args.turns,
              "vision_frozen": frozen, "seed": job.seed,
              "records": len(records), "samples": len(rows), "threads": job.threads, **counts,
              "inputs": {"init": args.init, "data": args.data}}
    losses, times = job.train_and_save(model, processor, rows, stage, params, recipe=args.recipe,
                                       out=args.out, inputs=[args.init, args.data],
                                       max_steps=args.max_steps)
    print(f"sft: {len(rows)} samples ({args.turns}-turn, vision {'frozen' if frozen else 'trained'}), "
          f"{len(losses)} steps, loss {losses[0][1]:.3f} -> {losses[-1][1]:.3f}; "
          f"{times['total']:.0f}s -> {args.out}", file=sys.stderr)
    return 0
