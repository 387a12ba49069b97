# Shared helpers of the rules: the CLI call, and the profile each output path names.

import os
from pathlib import Path

# The MLflow store every job logs its run to (created once by rule mlflow_store, before any job).
STORE = "results/mlflow.db"


def _python():
    """The interpreter of the environment that runs Snakemake (make installs the package there),
    spelled one way: `snakemake` (python3 shebang) and `python -m snakemake` must give the same
    shell commands, or Snakemake sees changed code and reruns everything. A cluster job with an
    environment of its own sets SOCIALNAV_PYTHON=python."""
    if "SOCIALNAV_PYTHON" in os.environ:
        return os.environ["SOCIALNAV_PYTHON"]
    env_python = Path(sys.prefix) / "bin" / "python"
    return str(env_python) if env_python.exists() else sys.executable


PY = f"{_python()} -m socialnav_moe"


def cli(stage):
    """The shell prefix of one stage: its subcommand with the workflow's config and profile."""
    return (f"OMP_NUM_THREADS={{threads}} {PY} {stage} --config {CONFIGFILE}"
            " --profile {wildcards.profile}")


def settings(profile):
    return C.profile_settings(config, profile)


wildcard_constraints:
    profile="smoke|tiny|paper",
