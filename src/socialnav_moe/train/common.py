"""Shared pieces of the training stages (``pretrain_lm``, ``align``, ``sft``, ``moeft``, ``rft``).

* **The stage's job** (:func:`start_job`): the preamble every training handler runs first (the
  timer, torch threads, no progress bars, the config and profile, the seed), returning a
  :class:`StageJob` that opens the stage's MLflow run and trains and saves the model in it
  (:meth:`StageJob.fit_and_save`; :meth:`StageJob.train_and_save` for the SFT-style stages).
  A handler's ``ctx`` is always the CLI's :class:`~socialnav_moe.context.Context`.
* **Training** (:func:`train`): the rows of :mod:`socialnav_moe.train.rows` through the trainer
  of :mod:`socialnav_moe.train.trainer`; :func:`run_trainer` runs any TRL trainer (SFT, GRPO,
  DPO) in a scratch folder.
* **Tracking**: :class:`MetricLogger` sends ``loss`` (and grad norm, learning rate, token
  accuracy, aux loss) per step to the MLflow run, batched.
* **Timing**: :class:`~socialnav_moe.proc.Timer` splits the
  wall time since the process started into ``start`` (imports, config, model build/load,
  trainer set-up), ``data``, ``steps`` and ``save``, and prints it to stderr at the end.
"""

from __future__ import annotations

import shutil
import sys
import tempfile
import time
from dataclasses import dataclass
from typing import Callable

from socialnav_moe.context import Context
from socialnav_moe.proc import Stopwatch, Timer, quiet, set_threads
from socialnav_moe.settings import ProfileSettings
from socialnav_moe.train.checkpoints import Resume
from socialnav_moe.train.rows import row_length, to_dataset
from socialnav_moe.train.trainer import trainer_class, training_args
from socialnav_moe.training_settings import StageSettings


def parse_bool(value: str | bool) -> bool:
    """``true/false/yes/no/1/0`` -> bool (argparse helper)."""
    if isinstance(value, bool):
        return value
    v = str(value).strip().lower()
    if v in ("true", "yes", "1", "frozen"):
        return True
    if v in ("false", "no", "0", "trained"):
        return False
    raise ValueError(f"expected true or false, got {value!r}")


# ----------------------------------------------------------------------------- freezing
def freeze(module) -> None:
    """``requires_grad=False`` for every parameter of ``module``."""
    for p in module.parameters():
        p.requires_grad_(False)


def unfreeze(module) -> None:
    for p in module.parameters():
        p.requires_grad_(True)


def trainable_counts(model) -> dict[str, int]:
    total = sum(p.numel() for p in model.parameters())
    trainable = sum(p.numel() for p in model.parameters() if p.requires_grad)
    return {"parameters": total, "trainable": trainable}


LOGGED_KEYS = ("loss", "grad_norm", "learning_rate", "mean_token_accuracy", "aux_loss")


def metric_logger(ml=None, flush_every: int = 100, progress=sys.stderr):
    """A ``TrainerCallback`` keeping ``(step, loss)`` and sending per-step metrics to MLflow.

    Every tenth of the run (and at the last step) one progress line goes to ``progress``
    (``None``: silent): ``step i/n loss x elapsed ys``.
    """
    from transformers import TrainerCallback

    from socialnav_moe.proc import is_main_process

    if not is_main_process():  # one progress line per step, from rank 0
        progress = None

    class MetricLogger(TrainerCallback):
        KEYS = LOGGED_KEYS

        def __init__(self):
            self.ml, self.losses, self.pending = ml, [], []
            self.t0 = time.perf_counter()

        def on_train_begin(self, args, state, control, **kwargs):
            # resumed: the losses before the checkpoint, from its trainer state
            if state.global_step and not self.losses:
                self.losses = [(int(h["step"]), float(h["loss"])) for h in state.log_history
                               if "loss" in h and "step" in h]

        def on_log(self, args, state, control, logs=None, **kwargs):
            if not logs or "loss" not in logs:
                return
            step = int(state.global_step)
            self.losses.append((step, float(logs["loss"])))
            total = int(state.max_steps or 0)
            if progress is not None and total and (step % max(1, total // 10) == 0 or step == total):
                print(f"step {step}/{total} loss {float(logs['loss']):.4f} "
                      f"elapsed {time.perf_counter() - self.t0:.1f}s", file=progress, flush=True)
            ts = int(time.time() * 1000)
            for k in self.KEYS:
                if k in logs and logs[k] is not None:
                    self.pending.append((k, float(logs[k]), ts, step))
            if len(self.pending) >= flush_every:
                self.flush()

        def on_train_end(self, args, state, control, **kwargs):
            self.flush()

        def flush(self):
            run = self.ml.active_run() if self.ml is not None and self.pending else None
            if run is None:  # no store, nothing pending, or a rank other than 0 (NoRun)
                self.pending = []
                return
            from mlflow.entities import Metric

            metrics = [Metric(k, v, ts, s) for k, v, ts, s in self.pending]
            client = self.ml.tracking.MlflowClient()
            for i in range(0, len(metrics), 1000):
                client.log_batch(run.info.run_id, metrics=metrics[i:i + 1000])
            self.pending = []

    return MetricLogger()


def run_trainer(model, seed: int, prefix: str, build: Callable[[str], tuple], *,
                before: Callable[[], object] | None = None,
                after: Callable[[], object] | None = None, resume: Resume | None = None):
    """Seed, build a TRL trainer in a scratch folder and train it; ``model`` is left in eval mode.

    ``build(work_dir) -> (trainer, logger)``; the trainer's stdout printer is removed (the
    metrics go to MLflow); ``before()`` runs just before ``trainer.train()``, ``after()`` just
    after it. The scratch folder is removed however training ends. With ``resume``
    (:class:`~socialnav_moe.train.checkpoints.Resume`) the work folder is its checkpoint folder
    instead, kept when training fails, and training continues from its newest complete
    checkpoint (one progress line says which). Returns ``(trainer, logger, stopwatch)``, the
    stopwatch holding the wall and CPU seconds of ``trainer.train()``. Without a GPU the decoder
    attends through :func:`socialnav_moe.model.attention.unpadded_sdpa` meanwhile (the same
    numbers, less work).
    """
    import torch
    from transformers import PrinterCallback, set_seed

    from socialnav_moe.model.attention import unpadded_attention

    set_seed(int(seed))
    work = str(resume.folder) if resume is not None else tempfile.mkdtemp(prefix=prefix)
    try:
        trainer, logger = build(work)
        trainer.remove_callback(PrinterCallback)  # the loss goes to MLflow, not stdout
        checkpoint = resume.checkpoint() if resume is not None else None
        if checkpoint is not None:
            print(f"resuming from {checkpoint}", file=sys.stderr, flush=True)
        if before is not None:
            before()
        total = Stopwatch()
        with unpadded_attention(model, enabled=not torch.cuda.is_available()), total:
            trainer.train(resume_from_checkpoint=str(checkpoint) if checkpoint else None)
        if after is not None:
            after()
    finally:
        if resume is None:
            shutil.rmtree(work, ignore_errors=True)
    model.eval()
    return trainer, logger, total


def train(model, processor, rows: list[dict], settings: StageSettings, seed: int, *, ml=None,
          timer: Timer | None = None, max_steps: int | None = None,
          resume: Resume | None = None) -> list[tuple[int, float]]:
    """Train ``model`` in place on ``rows`` with the stage ``settings``; return ``(step, loss)``
    (a resumed run's too: the steps before the checkpoint come from its trainer state).

    Parameters with ``requires_grad=False`` are left out of the optimiser (bitwise unchanged).
    ``resume``: checkpoints every ``settings.checkpoint_steps`` steps in its folder, and
    continue from the newest (:func:`run_trainer`).
    """
    quiet()
    timer = timer or Timer(since_process_start=False)
    dataset = to_dataset(rows)
    timer.mark("data")

    def build(work: str):
        args = training_args(settings, seed, work, max_steps,
                             checkpoint_steps=settings.checkpoint_steps if resume else None)
        logger = metric_logger(ml)
        return trainer_class()(model=model, args=args, train_dataset=dataset,
                               processing_class=processor, callbacks=[logger],
                               lengths=([row_length(r) for r in rows]
                                        if settings.group_by_length else None)), logger

    _, logger, _ = run_trainer(model, seed, "socialnav-trainer-", build, resume=resume,
                               before=lambda: timer.mark("start"), after=lambda: timer.mark("steps"))
    return logger.losses


def image_mean_std(vision: str):
    """The normalisation the tiny towers were pretrained with (shared with the VLM processor)."""
    from socialnav_moe.train.vision.tower import IMAGE_MEAN_STD

    mean, std = IMAGE_MEAN_STD[vision]
    return list(mean), list(std)


# ----------------------------------------------------------------------------- stage set-up
@dataclass
class StageJob:
    """One training stage's job: what its handler set up before its own work (:func:`start_job`)."""

    stage: str       # the stage's name: MLflow rule, timing label, ``train.<stage>`` block
    profile: str     # ``--profile``, else the config's ``profile``
    settings: ProfileSettings
    seed: int
    threads: int     # torch threads (:func:`set_threads`)
    timer: Timer

    def stage_settings(self) -> StageSettings:
        """``profiles.<profile>.train.<stage>`` of an SFT-style stage."""
        return self.settings.stage(self.stage)

    def run(self, params: dict, recipe: str | None):
        """The stage's MLflow run (rule = the stage), tagged with the recipe and the seed."""
        from socialnav_moe import tracking

        return tracking.run(self.stage, self.profile, params=params, recipe=recipe, seed=self.seed)

    def fit_and_save(self, model, processor, settings, params: dict, fit: Callable, *, recipe: str | None,
                     out, inputs: list, max_steps: int | None = None) -> tuple[object, dict[str, float]]:
        """The shared path of every training stage: in the stage's MLflow run, ``fit(ml, resume)``
        (the stage's own training), then save the model to ``out`` and report the timing;
        returns ``(what fit returned, times)``. ``settings`` (a :class:`StageSettings` or
        ``RFTSettings``): where it has a ``lora`` (SFT, RFT) the language model trains through LoRA adapters, merged
        before the save (:mod:`socialnav_moe.train.lora`); with ``checkpoint_steps`` the stage
        checkpoints into ``<out>.resume`` and resumes from it when ``params`` and the files of
        ``inputs`` are those of the run that left it (:mod:`socialnav_moe.train.checkpoints`)."""
        from socialnav_moe.model.weights import save

        adapters = getattr(settings, "lora", None)   # only SFT's and RFT's settings have one
        if adapters is not None:
            from socialnav_moe.train import lora

            params = {**params, "lora_layers": lora.attach(model, adapters, self.seed),
                      **trainable_counts(model)}
        resume = (Resume.prepare(out, {**params, "max_steps": max_steps}, inputs)
                  if settings.checkpoint_steps else None)
        with self.run(params, recipe) as ml:
            self.timer.mark("start")
            result = fit(ml, resume)
            if adapters is not None:
                lora.merge(model)
            save(model, processor, out)
            if resume is not None:
                resume.done()
            self.timer.mark("save")
            times = self.timer.report(self.stage, ml)
        return result, times

    def train_and_save(self, model, processor, rows: list[dict], settings: StageSettings, params: dict, *,
                       recipe: str | None, out, inputs: list, max_steps: int | None = None
                       ) -> tuple[list[tuple[int, float]], dict[str, float]]:
        """An SFT-style stage (align, sft, moeft): :func:`train` on ``rows`` through
        :meth:`fit_and_save`; returns ``(losses, times)``."""
        def fit(ml, resume):
            return train(model, processor, rows, settings, self.seed, ml=ml, timer=self.timer,
                         max_steps=max_steps, resume=resume)

        return self.fit_and_save(model, processor, settings, params, fit, recipe=recipe, out=out, inputs=inputs,
                                 max_steps=max_steps)


def start_job(args, ctx: Context, stage: str, timer: Timer | None = None) -> StageJob:
    """The preamble of the ``align`` / ``sft`` / ``moeft`` / ``rft`` handlers.

    ``timer`` (default: a :class:`Timer` counting from the process start), torch threads from
    ``$OMP_NUM_THREADS`` (:func:`set_threads`), no progress bars (:func:`quiet`), the CLI's
    config, profile and settings (``ctx``) and ``args.seed``.
    """
    timer = Timer() if timer is None else timer
    threads = set_threads()
    quiet()
    return StageJob(stage, ctx.profile, ctx.settings, args.seed, threads, timer)
