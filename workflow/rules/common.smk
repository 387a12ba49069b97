# Shared helpers of the rules: the CLI call, and the profile each output path names.

import os

# The interpreter that runs Snakemake has the package (make installs both in .venv); a cluster
# job with its own environment sets SOCIALNAV_PYTHON=python.
# The MLflow store every job logs its run to (created once by rule mlflow_store, before any job).
STORE = "results/mlflow.db"

PY = f"{os.environ.get('SOCIALNAV_PYTHON', sys.executable)} -m socialnav_moe"


def cli(stage):
    """The shell prefix of one stage: its subcommand with the workflow's config and profile."""
    return (f"OMP_NUM_THREADS={{threads}} {PY} {stage} --config {CONFIGFILE}"
            " --profile {wildcards.profile}")


def settings(profile):
    return C.profile_settings(config, profile)


wildcard_constraints:
    profile="smoke|tiny|paper",
