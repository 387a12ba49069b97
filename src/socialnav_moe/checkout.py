"""The workflow's own files in a checkout, and a results-free copy of them.

The workflow tests and ``benchmarks/gpu_bench.py`` run the DAG in such a copy, so that no
run touches the checkout's ``results/``.
"""

from __future__ import annotations

import shutil
from pathlib import Path

# The smoke targets that run every stage once (Table I's chain and the dataset report).
SMOKE_TARGETS = ["table1", "reports/smoke/tables/dataset_stats.csv"]
# What a copy of the workflow needs: the rules, the config, the rules' conda environment file
# (Snakemake records it with each job) and the profiles.
WORKFLOW_FILES = ("Snakefile", "config.yaml", "workflow", "envs", "profiles")


def copy_workflow(src: Path, dst: Path) -> None:
    """The workflow's files of ``src`` into ``dst`` (no results)."""
    for name in WORKFLOW_FILES:
        (shutil.copytree if (src / name).is_dir() else shutil.copy)(src / name, dst / name)
