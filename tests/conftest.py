import os

# Small, deterministic CPU runs: one thread per test process.
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")


from pathlib import Path  # noqa: E402

import pytest  # noqa: E402

CONFIG = str(Path(__file__).resolve().parents[1] / "config.yaml")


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


SMOKE_TARGETS = ["table1", "reports/smoke/tables/dataset_stats.csv"]
# What a copy of the workflow needs: the rules, the config, the rules' conda environment file
# (Snakemake records it with each job) and the profiles.
WORKFLOW_FILES = ("Snakefile", "config.yaml", "workflow", "envs", "profiles")


def copy_workflow(src: Path, dst: Path) -> None:
    """The workflow's files of ``src`` into ``dst`` (no results)."""
    import shutil

    for name in WORKFLOW_FILES:
        (shutil.copytree if (src / name).is_dir() else shutil.copy)(src / name, dst / name)


def run_snakemake(*args, cwd, timeout=900):
    """``python -m snakemake --nolock ARGS`` in ``cwd``, with the workflow's own MLflow store
    (results/mlflow.db), whatever another test left in the environment."""
    import subprocess
    import sys

    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    return subprocess.run([sys.executable, "-m", "snakemake", "--nolock", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout, env=env)


@pytest.fixture(scope="session")
def smoke_table1(tmp_path_factory):
    """A tmp copy of the workflow with the smoke profile's Table I and dataset report built
    (every stage of the final recipe): ``(tree, completed process)``. Built once per session;
    the tests that use it leave its config and outputs as they found them."""

    root = Path(__file__).resolve().parents[1]
    tree = tmp_path_factory.mktemp("smoke-table1")
    copy_workflow(root, tree)
    res = run_snakemake("--cores", "2", "--config", "profile=smoke", "--", *SMOKE_TARGETS, cwd=tree)
    assert res.returncode == 0, res.stderr[-3000:]
    return tree, res
