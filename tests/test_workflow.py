"""The Snakemake DAG: config validation at load, the dry-run DAG, and the smoke data report."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = [sys.executable, "-m", "snakemake"]


def snakemake(*args, cwd=ROOT):
    return subprocess.run([*SNAKEMAKE, "--nolock", *args], cwd=cwd, capture_output=True,
                          text=True, timeout=600)


@pytest.mark.parametrize("override, expected", [
    ("profile=huge", "error: config.yaml:profile: 'huge' is not one of"),
    ("colour=1", "('colour' was unexpected)"),
])
def test_bad_config_stops_with_one_line(override, expected):
    res = snakemake("-n", "--config", override, "--", "reports/all")
    assert res.returncode != 0
    errors = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(errors) == 1 and errors[0].startswith("error: ") and expected in errors[0]


@pytest.mark.parametrize("profile", ["smoke", "tiny", "paper"])
def test_dry_run_builds_the_dag(profile):
    res = snakemake("-n", "--config", f"profile={profile}", "--", "reports/all")
    assert res.returncode == 0, res.stderr[-2000:]
    rule = "synth" if profile != "paper" else "import_snei"
    assert rule in res.stdout and "augment" in res.stdout and "report_data" in res.stdout


@pytest.mark.slow
def test_smoke_data_report_end_to_end(tmp_path):
    for name in ("Snakefile", "config.yaml", "workflow"):
        src = ROOT / name
        (shutil.copytree if src.is_dir() else shutil.copy)(src, tmp_path / name)
    res = snakemake("--cores", "2", "--config", "profile=smoke", "--", "reports/all", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    listed = (tmp_path / "reports" / "all").read_text().split()
    assert len(listed) == 4 and all((tmp_path / p).stat().st_size > 0 for p in listed)
    stats = (tmp_path / "reports/smoke/tables/dataset_stats.csv").read_text().splitlines()
    assert stats[0] == "section,key,train,train_augmented,test"
    assert "size,samples,24,48,8" in stats
    # a second run has nothing to do
    res = snakemake("--cores", "2", "--config", "profile=smoke", "-n", "--", "reports/all",
                    cwd=tmp_path)
    assert "Nothing to be done" in res.stdout + res.stderr
