"""A results-free copy of the workflow, and the smoke targets a copy is run on.

Shared by ``gpu_bench.py`` (the smoke chain on a GPU machine) and the workflow tests
(``tests/conftest.py``), so that a benchmark does not import the test suite.
"""

from __future__ import annotations

import shutil
from pathlib import Path

SMOKE_TARGETS = ["table1", "reports/smoke/tables/dataset_stats.csv"]
# What a copy of the workflow needs: the rules, the config, the rules' conda environment file
# (Snakemake records it with each job) and the profiles.
WORKFLOW_FILES = ("Snakefile", "config.yaml", "workflow", "envs", "profiles")


def copy_workflow(src: Path, dst: Path) -> None:
    """The workflow's files of ``src`` into ``dst`` (no results)."""
    for name in WORKFLOW_FILES:
        (shutil.copytree if (src / name).is_dir() else shutil.copy)(src / name, dst / name)
