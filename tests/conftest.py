import os

# Small, deterministic CPU runs: one thread per test process.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")


import contextlib  # noqa: E402
import importlib.util  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

from socialnav_moe.checkout import SMOKE_TARGETS, copy_workflow  # noqa: E402

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
CONFIG = str(Path(__file__).resolve().parents[1] / "config.yaml")


# The files that take longest (``pytest --durations``), first: ``--dist loadfile`` hands files to
# the two workers in collection order, so a long file collected last (alphabetically) would
# leave one worker idle while the other finishes it.
LONGEST_FIRST = ("test_rule_params.py", "test_paper_formats.py", "test_sweep.py", "test_workflow.py",
                 "test_documented_commands.py", "test_score.py", "test_tracking.py", "test_distributed.py")


def pytest_collection_modifyitems(items):
    rank = {name: i for i, name in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))   # stable: the rest as collected


@contextlib.contextmanager
def benchmark_module(name: str, helpers: tuple[str, ...] = ()):
    """``benchmarks/<name>.py`` imported as module ``name``, as ``python benchmarks/<name>.py``
    would see it (its folder first on the path, for the benches it imports; registered in
    ``sys.modules``, where dataclasses look their module up); it, the ``helpers`` it imports and
    the path entry are dropped afterwards."""
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    sys.path.insert(0, str(BENCHMARKS))
    try:
        spec.loader.exec_module(mod)
        yield mod
    finally:
        sys.path.remove(str(BENCHMARKS))
        for n in (name, *helpers):
            sys.modules.pop(n, None)


@pytest.fixture(autouse=True, scope="session")
def _session_mlflow_store(tmp_path_factory):
    """No test writes into the checkout's own MLflow store (results/mlflow.db, the user's runs):
    a tracked stage that a test runs without a store of its own logs into this session's."""
    if os.environ.get("MLFLOW_TRACKING_URI"):
        yield
        return
    os.environ["MLFLOW_TRACKING_URI"] = f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'mlflow.db'}"
    try:
        yield
    finally:
        os.environ.pop("MLFLOW_TRACKING_URI", None)


@pytest.fixture(scope="session")
def smoke_data(tmp_path_factory):
    """The smoke profile's synthetic train/test set (no pretraining corpus), made once."""
    from socialnav_moe import config
    from socialnav_moe.data import synth

    root = tmp_path_factory.mktemp("smoke-data")
    from socialnav_moe.settings import profile_settings

    synth.generate(profile_settings(config.load(CONFIG), "smoke").data, root / "data", None, workers=1)
    return root / "data"


def smoke_align(root: Path, pretrain_scenes: int = 96) -> dict:
    """A smoke data set, tokenizer, SigLIP tower and a Step I model (2 steps) under ``root``,
    for the in-process stage tests: ``{"root", "data", "pretrain", "align", "tower", "settings"}``."""
    import dataclasses

    from socialnav_moe import cli, config
    from socialnav_moe.data import synth
    from socialnav_moe.settings import profile_settings
    from socialnav_moe.train.vision.tower import build_tower

    def run_cli(*args) -> int:
        return cli.main([str(a) for a in args])

    settings = profile_settings(config.load(CONFIG), "smoke")
    data, pre = root / "data", root / "pretrain"
    synth.generate(dataclasses.replace(settings.data, pretrain_scenes=pretrain_scenes), data, pre, workers=1)
    assert run_cli("tokenizer", "--config", CONFIG, "--profile", "smoke", "--data", data,
                   "--corpus", pre, "--out", root / "tok") == 0
    tower = build_tower("siglip", settings.model.vision, seed=3)
    tower.save_pretrained(str(root / "pv" / "tower"))
    assert run_cli("align", "--config", CONFIG, "--profile", "smoke", "--slm", "phi",
                   "--vision", "siglip", "--tower", root / "pv", "--tokenizer", root / "tok",
                   "--corpus", pre, "--out", root / "align", "--max-steps", 2) == 0
    return {"root": root, "data": data, "pretrain": pre, "align": root / "align", "tower": tower,
            "settings": settings}


@pytest.fixture(scope="session")
def stage_env(tmp_path_factory):
    """:func:`smoke_align` once per session, for the stage tests that only read it."""
    return smoke_align(tmp_path_factory.mktemp("stage-env"))


class Stop(Exception):
    """The interruption of a 'killed' training run (:func:`stop_after_step`)."""


def stop_after_step(monkeypatch, module, step: int) -> None:
    """Make the next trainer built through ``module.metric_logger`` raise :class:`Stop` after
    optimiser step ``step``: its checkpoints so far stay on disk, as a job killed there would
    leave them."""
    base = module.metric_logger

    def logger(*a, **kw):
        cb = base(*a, **kw)

        def on_step_end(args, state, control, **kwargs):
            if state.global_step == step:
                raise Stop(step)

        cb.on_step_end = on_step_end
        return cb

    monkeypatch.setattr(module, "metric_logger", logger)


def run_snakemake(*args, cwd, timeout=900):
    """``python -m snakemake --nolock ARGS`` in ``cwd``, with the workflow's own MLflow store
    (results/mlflow.db), whatever another test left in the environment; run in a fork of a
    process that has imported Snakemake once (tests/forked_snakemake.py)."""
    import forked_snakemake

    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    return forked_snakemake.run("--nolock", *args, cwd=cwd, env=env, timeout=timeout)


@pytest.fixture(scope="session")
def smoke_table1(tmp_path_factory, worker_id):
    """A tmp copy of the workflow with the smoke profile's Table I and dataset report built
    (every stage of the final recipe): ``(tree, completed process)``. Built once per session,
    under a file lock when pytest-xdist runs several workers (the first worker that asks builds
    it, the others wait and read it); the tests that use it leave its config and outputs as
    they found them (a test that edits it works on a copy)."""
    import pickle
    import shutil

    from filelock import FileLock

    root = Path(__file__).resolve().parents[1]
    shared = tmp_path_factory.getbasetemp()
    if worker_id != "master":
        shared = shared.parent          # the base folder every worker's own folder lies in
    tree, done = shared / "smoke-table1", shared / "smoke-table1.done"
    with FileLock(str(shared / "smoke-table1.lock")):
        if not done.exists():
            shutil.rmtree(tree, ignore_errors=True)     # what a failed build left
            tree.mkdir()
            copy_workflow(root, tree)
            res = run_snakemake("--cores", "2", "--config", "profile=smoke", "--", *SMOKE_TARGETS, cwd=tree)
            assert res.returncode == 0, res.stderr[-3000:]
            done.write_bytes(pickle.dumps(res))
        return tree, pickle.loads(done.read_bytes())
