"""MLflow: one run per job, tagged with rule, profile, recipe, seed and git commit.

The store is ``$MLFLOW_TRACKING_URI`` when set (a tracking server on a cluster), else a local
SQLite file ``results/mlflow.db`` (browse it with ``mlflow ui --backend-store-uri
sqlite:///results/mlflow.db`` from the repository root). SQLite must be created once before
parallel jobs write to it: the workflow's ``mlflow_store`` rule calls :func:`init_store`.
"""

from __future__ import annotations

import contextlib
import functools
import os
import subprocess
import time
from pathlib import Path
from typing import Iterator, Mapping

DEFAULT_DB = Path("results") / "mlflow.db"
ARTIFACTS_DIR = "mlartifacts"   # beside a SQLite store: results/mlartifacts for the default


def tracking_uri() -> str:
    """``MLFLOW_TRACKING_URI``, else the SQLite store under the working directory (absolute:
    MLflow caches one store per URI, so a relative one would follow the first directory used)."""
    return os.environ.get("MLFLOW_TRACKING_URI") or f"sqlite:///{DEFAULT_DB.resolve()}"


def experiment_name(profile: str) -> str:
    return f"socialnav-moe-{profile}"


# What a run itself rewrites (the report, the benchmarks' results): a tracked file there that
# differs from HEAD says nothing about the code and config the run was made with.
RUN_OUTPUTS = ("reports", "benchmarks/results")


@functools.lru_cache(maxsize=1)
def _git_state() -> tuple[str, tuple[str, ...]]:
    """HEAD's hash and the tracked files, outside :data:`RUN_OUTPUTS`, that differ from it;
    ``("unknown", ())`` outside git."""
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              check=True).stdout.strip()
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no", "--",
                                 ":(top)", *(f":(top,exclude){p}" for p in RUN_OUTPUTS)],
                                capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return "unknown", ()
    return head, tuple(sorted(line[3:] for line in status.splitlines() if line.strip()))


def git_commit() -> str:
    """HEAD's hash, with ``-dirty`` when tracked files (not run outputs) differ from it;
    ``unknown`` outside git."""
    head, changed = _git_state()
    return head + ("-dirty" if changed else "")


def git_changed_files() -> tuple[str, ...]:
    """The tracked files that differ from HEAD (what ``-dirty`` means)."""
    return _git_state()[1]


# MLflow 3's UI opens an experiment without this tag on its GenAI onboarding page, not its runs.
EXPERIMENT_TAGS = {"mlflow.experimentKind": "custom_model_development"}


def _experiment(mlflow, profile: str) -> str:
    name = experiment_name(profile)
    exp = mlflow.get_experiment_by_name(name)
    if exp is not None:
        for key, value in EXPERIMENT_TAGS.items():
            if exp.tags.get(key) != value:
                mlflow.MlflowClient().set_experiment_tag(exp.experiment_id, key, value)
        return exp.experiment_id
    return mlflow.create_experiment(name, artifact_location=artifact_location(tracking_uri()),
                                    tags=EXPERIMENT_TAGS)


def artifact_location(uri: str) -> str | None:
    """Where a new experiment keeps its artifacts: ``mlartifacts/`` beside a SQLite store's file
    (``results/mlartifacts`` for the default store, a test's own folder for a test's store),
    never MLflow's default ``./mlruns`` under whatever the working directory is; None (the
    server's own artifact store) for a tracking server."""
    if uri.startswith("sqlite:///"):
        return (Path(uri.removeprefix("sqlite:///")).parent / ARTIFACTS_DIR).resolve().as_uri()
    return None


def chain_tags(recipe: str) -> dict[str, str]:
    """Tags shared by the stages of one chain, so the runs table filters it with one equality:
    ``backbone`` (``phi-siglip``: Step I onwards) and, from SFT on, ``chain``
    (``phi-siglip/frozen-multi-augmented``: SFT, RFT, MoEFT and their evaluations)."""
    parts = recipe.split("/")
    tags = {"backbone": parts[0]}
    if len(parts) >= 2 and parts[1] != "align":
        tags["chain"] = "/".join(parts[:2])
    return tags


def _connect():
    """``mlflow``, pointed at :func:`tracking_uri`. A new SQLite store's table set-up is not
    reported on stderr, where a stage's one ``error:`` line would drown in it."""
    import logging

    import mlflow

    for name in ("mlflow.store.db.utils", "alembic"):
        logging.getLogger(name).setLevel(logging.WARNING)
    mlflow.set_tracking_uri(tracking_uri())
    return mlflow


def init_store(profiles: list[str]) -> None:
    """Create the store's tables and one experiment per profile (run once, before jobs)."""
    DEFAULT_DB.parent.mkdir(parents=True, exist_ok=True)
    mlflow = _connect()
    for profile in profiles:
        _experiment(mlflow, profile)


def _flatten(d: Mapping, prefix: str = "") -> dict[str, object]:
    out: dict[str, object] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


class NoRun:
    """What :func:`run` yields in the ranks other than 0 of a distributed launch: the logging
    calls of the ``mlflow`` module a stage makes, doing nothing (one run per job, from rank 0)."""

    def active_run(self):
        return None

    def log_metrics(self, *a, **kw):
        pass

    log_metric = log_params = log_param = set_tags = set_tag = log_dict = log_text = log_metrics


_JOB_START: list[float] = []


def mark_job_start() -> None:
    """Note that a job starts now (``cli.main`` does, for each subcommand it runs), or, in the
    fork server's child, when its job's process did (:func:`socialnav_moe.proc.process_start`)."""
    from socialnav_moe.proc import delegated_start

    _JOB_START[:] = [delegated_start() or time.time()]


def job_start_ms() -> int:
    """When the job started (:func:`mark_job_start`; else now), in ms since the epoch: a stage
    opens its run once it has its results, and the run is to span the whole job (its MLflow
    duration is the stage's, model loading and training included)."""
    return int(1000 * (_JOB_START[0] if _JOB_START else time.time()))


@contextlib.contextmanager
def run(rule: str, profile: str, params: Mapping | None = None, recipe: str | None = None,
        seed: int | None = None) -> Iterator[object]:
    """An MLflow run for one job, started at the job's start (:func:`job_start_ms`); yields the
    ``mlflow`` module for ``log_metric`` etc. A job
    that raises leaves its run FAILED (MLflow's ``start_run`` context), never RUNNING. In a
    distributed launch only rank 0 opens the run; the other ranks get a :class:`NoRun`."""
    from socialnav_moe.proc import is_main_process

    if not is_main_process():
        yield NoRun()
        return
    mlflow = _connect()
    tags = {"rule": rule, "profile": profile, "git_commit": git_commit()}
    if recipe is not None:
        tags.update(recipe=recipe, **chain_tags(recipe))
    if seed is not None:
        tags["seed"] = str(seed)
    name = "/".join(str(x) for x in (rule, recipe, None if seed is None else f"seed{seed}") if x)
    created = mlflow.MlflowClient().create_run(_experiment(mlflow, profile), start_time=job_start_ms(),
                                               tags=tags, run_name=name)
    with mlflow.start_run(run_id=created.info.run_id):
        if params:
            mlflow.log_params({k: str(v)[:500] for k, v in _flatten(params).items()})
        yield mlflow
