"""Process helpers of every stage (the ground floor: imports nothing of the package).

* :func:`accelerator` names the device a stage computes on.
* :func:`quiet` turns off the progress bars of transformers and datasets; :func:`set_threads`
  gives torch ``$OMP_NUM_THREADS`` threads.

* :class:`Timer` splits the wall time since the process started into ``start`` (imports,
  config, model build/load, trainer set-up), ``data``, ``steps`` and ``save``, and prints it to
  stderr at the end.
* :class:`PhaseTimer` is a :class:`Timer` that also keeps the process CPU seconds of every
  phase (RFT's ``rft.json``).
* :class:`Stopwatch` accumulates the wall and CPU seconds of a repeated phase (RFT's
  generation, reward, update).
"""

from __future__ import annotations

import os
import sys
import time


def accelerator() -> str:
    """``"cuda:<local rank>"`` where a CUDA GPU is visible, else ``"cpu"``: where a stage puts
    its models (the policy before RFT's own evaluation and DPO's sampling, the scorers). Under a
    distributed launcher each process takes the GPU of its ``LOCAL_RANK``."""
    import torch

    return f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available() else "cpu"


def is_main_process() -> bool:
    """True in a single process and in rank 0 of a distributed launch: the one process that
    saves models, writes result files and logs to MLflow."""
    return int(os.environ.get("RANK", "0")) == 0


def quiet() -> None:
    """No progress bars from transformers / datasets (weights loading, shard writing, map)."""
    from transformers.utils import logging as hf_logging

    hf_logging.disable_progress_bar()
    try:
        import datasets

        datasets.disable_progress_bars()
    except ImportError:  # pragma: no cover
        pass


def set_threads() -> int:
    """``torch.set_num_threads($OMP_NUM_THREADS)`` (all cores if unset); returns the count.

    The workflow runs two jobs side by side on two cores and gives each ``OMP_NUM_THREADS=1``.
    """
    import torch

    n = int(os.environ.get("OMP_NUM_THREADS") or os.cpu_count() or 1)
    torch.set_num_threads(max(1, n))
    return max(1, n)


_DELEGATED: list[float] = []  # in a fork server's child: when its job's own process started


def mark_delegated_start(started: float) -> None:
    """In the workflow's fork server's child (``socialnav_moe/worker.py``): the job's process
    started at ``started``, before the fork. Kept in this process only: a subprocess the job
    starts has its own start."""
    _DELEGATED[:] = [float(started)]


def delegated_start() -> float | None:
    """When the job this forked child runs started (:func:`mark_delegated_start`), or None."""
    return _DELEGATED[0] if _DELEGATED else None


def process_start() -> float:
    """Wall-clock time this process started (psutil; else now); in a fork server's child, when
    its job's process did (:func:`delegated_start`)."""
    if _DELEGATED:
        return _DELEGATED[0]
    try:
        import psutil

        return float(psutil.Process(os.getpid()).create_time())
    except Exception:  # noqa: BLE001 - best effort
        return time.time()


class Timer:
    """Accumulates wall time per phase; the first phase starts when the process did."""

    ORDER = ("start", "data", "steps", "save")

    def __init__(self, since_process_start: bool = True):
        self.last = process_start() if since_process_start else time.time()
        self.phases: dict[str, float] = {}

    def mark(self, phase: str) -> float:
        """Charge the time since the previous mark to ``phase``; return it."""
        now = time.time()
        dt = max(0.0, now - self.last)
        self.phases[phase] = self.phases.get(phase, 0.0) + dt
        self.last = now
        return dt

    def as_dict(self) -> dict[str, float]:
        names = [p for p in self.ORDER if p in self.phases] + [p for p in self.phases if p not in self.ORDER]
        out = {p: round(self.phases[p], 2) for p in names}
        out["total"] = round(sum(self.phases.values()), 2)
        return out

    def report(self, stage: str, ml=None) -> dict[str, float]:
        d = self.as_dict()
        print(f"timing {stage}: " + ", ".join(f"{k} {v:.1f}s" for k, v in d.items()), file=sys.stderr)
        if ml is not None:
            ml.log_metrics({f"time_{k}_s": v for k, v in d.items()})
        return d


class Stopwatch:
    """Accumulated wall and CPU seconds of a repeated phase (``with sw: ...``). CPU time is
    the process's (all threads): on a shared machine it shows the work apart from waiting."""

    def __init__(self):
        self.wall = self.cpu = 0.0
        self.count = 0

    def __enter__(self):
        self._t = (time.perf_counter(), time.process_time())
        return self

    def __exit__(self, *exc):
        self.wall += time.perf_counter() - self._t[0]
        self.cpu += time.process_time() - self._t[1]
        self.count += 1
        return False

    def reset(self):
        self.wall = self.cpu = 0.0
        self.count = 0


class PhaseTimer(Timer):
    """:class:`Timer` that also keeps the process CPU seconds of every phase (RFT)."""

    def __init__(self):
        super().__init__()
        self.cpu_last, self.cpu = 0.0, {}  # process CPU time is 0 when the process starts

    def mark(self, phase: str) -> float:
        now = time.process_time()
        self.cpu[phase] = self.cpu.get(phase, 0.0) + now - self.cpu_last
        self.cpu_last = now
        return super().mark(phase)

    def split(self, wall: dict, cpu: dict, rest: str) -> None:
        """Charge the time since the last mark to the measured parts and the rest to ``rest``."""
        now, now_cpu = time.time(), time.process_time()
        dt, dc = max(0.0, now - self.last), now_cpu - self.cpu_last
        self.last, self.cpu_last = now, now_cpu
        for k in wall:
            self.phases[k] = self.phases.get(k, 0.0) + wall[k]
            self.cpu[k] = self.cpu.get(k, 0.0) + cpu.get(k, 0.0)
        self.phases[rest] = self.phases.get(rest, 0.0) + max(0.0, dt - sum(wall.values()))
        self.cpu[rest] = self.cpu.get(rest, 0.0) + max(0.0, dc - sum(cpu.values()))

    def cpu_dict(self) -> dict:
        out = {k: round(v, 2) for k, v in self.cpu.items()}
        out["total"] = round(time.process_time(), 2)
        return out
