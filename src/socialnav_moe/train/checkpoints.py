"""Checkpoint and resume of a training stage (``checkpoint_steps`` of a stage's settings).

A job killed at its wall-time limit (or by anything else) continues where its last checkpoint
left it when Snakemake reruns it:

* **Where**: ``<OUT>.resume/`` beside the stage's output (:func:`resume_dir`). Snakemake does not
  own that folder, so it survives the failed job whose outputs Snakemake deletes. It holds the
  Trainer's ``checkpoint-<step>/`` folders (weights, optimiser, scheduler, RNG states, trainer
  state; the last one only: ``save_total_limit=1``) and ``fingerprint.json``.
* **Which run it belongs to** (:func:`fingerprint`): a hash of the stage's MLflow params (the
  stage settings, recipe, seed, input paths, row counts) and of the size and modification time
  of every file of its inputs. A folder left by another configuration or older inputs is
  discarded, never resumed.
* **When it is used** (:meth:`Resume.checkpoint`): the newest ``checkpoint-<step>`` whose
  ``trainer_state.json`` exists (the Trainer writes it last, so a checkpoint cut short by the
  kill is skipped).
* **Weights**: saved and read back with our own strict key check
  (:class:`StrictCheckpointMixin`): the Trainer's own loader is ``load_state_dict(strict=False)``
  and would silently skip tensors of our MoE blocks. Everything else the Trainer reloads with
  ``torch.load(weights_only=True)`` (no arbitrary unpickling).
* **After a completed save** of the stage's output, the folder is removed (:meth:`Resume.done`).

The Trainer restores the optimiser, the schedule, the RNG states and the data order (it skips
the batches already seen), so a resumed run on a CPU ends with the same weights as one that
never stopped (``tests/test_interrupt.py``).
"""

from __future__ import annotations

import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

FINGERPRINT = "fingerprint.json"
STATE = "trainer_state.json"


def resume_dir(out) -> Path:
    """The checkpoint folder of a stage whose output is ``out``: ``<out>.resume`` beside it."""
    out = Path(out)
    return out.with_name(out.name + ".resume")


def _file_stats(path: Path) -> list:
    """``[relative name, size, mtime_ns]`` of a file, or of every file under a folder."""
    path = Path(path)
    if path.is_file():
        st = path.stat()
        return [[path.name, st.st_size, st.st_mtime_ns]]
    if not path.is_dir():
        return []
    stats = ((p, p.stat()) for p in sorted(path.rglob("*")) if p.is_file())
    return [[str(p.relative_to(path)), st.st_size, st.st_mtime_ns] for p, st in stats]


def fingerprint(params: dict, inputs: list) -> str:
    """A hash of the stage's params and of its input files' names, sizes and modification times."""
    blob = json.dumps({"params": params, "inputs": {str(p): _file_stats(Path(p)) for p in inputs}},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def save_kwargs(steps: int | None) -> dict:
    """The ``TrainingArguments`` of checkpointing every ``steps`` optimiser steps (None: none)."""
    if not steps:
        return {"save_strategy": "no"}
    return {"save_strategy": "steps", "save_steps": int(steps), "save_total_limit": 1,
            "save_only_model": False}


@dataclass(frozen=True)
class Resume:
    """The checkpoint folder of one stage run (see the module docstring)."""

    folder: Path
    key: str

    @classmethod
    def prepare(cls, out, params: dict, inputs: list) -> "Resume":
        """The folder for ``out``, emptied unless it belongs to this very run (same fingerprint).
        In a distributed launch rank 0 prepares it; the others only make sure it exists (the
        trainer's start-up joins all ranks before any of them looks for a checkpoint)."""
        from socialnav_moe.proc import is_main_process

        folder, key = resume_dir(out), fingerprint(params, inputs)
        stamp = folder / FINGERPRINT
        if not is_main_process():
            folder.mkdir(parents=True, exist_ok=True)
            return cls(folder, key)
        if folder.exists():
            try:
                same = json.loads(stamp.read_text(encoding="utf-8")).get("key") == key
            except (OSError, ValueError):
                same = False
            if not same:
                shutil.rmtree(folder)
        folder.mkdir(parents=True, exist_ok=True)
        if not stamp.is_file():
            stamp.write_text(json.dumps({"key": key}) + "\n", encoding="utf-8")
        return cls(folder, key)

    def checkpoint(self) -> Path | None:
        """The newest complete ``checkpoint-<step>`` folder, or None."""
        done = [p for p in self.folder.glob("checkpoint-*") if (p / STATE).is_file()
                and p.name.split("-")[-1].isdigit()]
        return max(done, key=lambda p: int(p.name.split("-")[-1])) if done else None

    def done(self) -> None:
        """Remove the folder (the stage's output is saved; rank 0 of a distributed launch)."""
        from socialnav_moe.proc import is_main_process

        if is_main_process():
            shutil.rmtree(self.folder, ignore_errors=True)


class StrictCheckpointMixin:
    """Trainer methods that write a checkpoint's weights under the model's own tensor names
    (``save_original_format=False``) and read them back with a strict key check
    (:func:`socialnav_moe.model.weights.check_keys`), instead of the Trainer's silent
    ``load_state_dict(strict=False)``. Only the main process writes."""

    def _save(self, output_dir=None, state_dict=None):
        output_dir = Path(output_dir or self.args.output_dir)
        if not self.args.should_save:
            return
        output_dir.mkdir(parents=True, exist_ok=True)
        model = self.accelerator.unwrap_model(self.model, keep_torch_compile=False)
        model.save_pretrained(output_dir, state_dict=state_dict, save_original_format=False)
        if self.processing_class is not None:
            self.processing_class.save_pretrained(output_dir)

    def _load_from_checkpoint(self, resume_from_checkpoint, model=None):
        from socialnav_moe.model.weights import check_keys, read_state_dict

        model = self.accelerator.unwrap_model(model if model is not None else self.model,
                                              keep_torch_compile=False)
        state = read_state_dict(resume_from_checkpoint)
        check_keys(model, state, where=str(resume_from_checkpoint))
        model.load_state_dict(state, strict=False)  # strictness checked above (tied keys aside)
