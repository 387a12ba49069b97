"""A second smoke run from a clean tree whose SFT job is killed with SIGKILL midway (issue 16,
items 1 and 2): Snakemake never takes the killed job's output as done, no orphan Python process
survives it, the rerun resumes the SFT from the checkpoint the killed job left (the smoke
profile checkpoints SFT every 3 steps), and it ends with the same dataset files, the same weights
of every stage and the same metrics as the uninterrupted run (the smoke_table1 fixture's: same
config and seeds). The killed run is built before the fixture is asked for, so that under
pytest-xdist another worker builds the fixture meanwhile."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import run_snakemake

from socialnav_moe.checkout import copy_workflow

ROOT = Path(__file__).resolve().parents[1]

CHAIN = "results/smoke/phi-siglip/frozen-multi-augmented/seed0/sft"
FINAL = f"{CHAIN}/gspo-ssr/moe-e4k1/metrics.json"
TIMING = ("fps", "seconds", "system")     # measured times and the machine, not results


def _sft_processes(tree: Path) -> list[int]:
    """PIDs of the processes running an SFT stage in ``tree`` (their working directory)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            cmd = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            if "socialnav_moe sft " in cmd and Path(os.readlink(proc / "cwd")) == tree:
                pids.append(int(proc.name))
        except (OSError, ValueError):
            continue
    return pids


def _processes_in(tree: Path) -> list[int]:
    """PIDs of every process working in ``tree`` (a stage, the jobs' fork server, its children)."""
    pids = []
    for proc in Path("/proc").iterdir():
        try:
            if proc.name.isdigit() and Path(os.readlink(proc / "cwd")) == tree:
                pids.append(int(proc.name))
        except (OSError, ValueError):
            continue
    return pids


def _tensors(model_dir: Path) -> dict:
    from safetensors.numpy import load_file

    return load_file(str(model_dir / "model.safetensors"))


def _results(metrics: dict) -> dict:
    return {k: v for k, v in metrics.items() if not k.startswith(TIMING)}


def _files(tree: Path, pattern: str) -> dict[str, Path]:
    return {str(p.relative_to(tree)): p for p in sorted((tree / "results").rglob(pattern))}


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("SLOW_CHECKS"),
                    reason="a second smoke chain from a clean tree (about 2.5 minutes); .ci/run sets SLOW_CHECKS=1")
def test_a_killed_sft_job_reruns_to_the_uninterrupted_result(request, tmp_path):
    tree = tmp_path / "tree"
    tree.mkdir()
    copy_workflow(ROOT, tree)
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    cmd = [sys.executable, "-m", "snakemake", "--nolock", "--cores", "1", "--config",
           "profile=smoke", "--", FINAL]
    job = subprocess.Popen(cmd, cwd=tree, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                           text=True, start_new_session=True)
    resume = tree / CHAIN / "model.resume"
    deadline, killed = time.time() + 900, []
    while time.time() < deadline and job.poll() is None and not killed:
        if list(resume.glob("checkpoint-*/trainer_state.json")):  # a checkpoint, not yet saved
            killed = _sft_processes(tree)
            for pid in killed:
                os.kill(pid, signal.SIGKILL)
        time.sleep(0.05)
    out, _ = job.communicate(timeout=300)
    assert killed, f"SFT was never caught running: {out[-2000:]}"
    assert job.returncode != 0, out[-2000:]
    time.sleep(1)
    assert _sft_processes(tree) == []                # no orphan left to write the model
    assert _processes_in(tree) == []                 # nor a worker's child, nor the worker
    assert not (tree / CHAIN / "model").exists()     # nothing partial taken as done
    assert not [p for p in (tree / CHAIN).glob(".model*")], "a temporary model folder was left"
    checkpoints = sorted(p.parent.name for p in resume.glob("checkpoint-*/trainer_state.json"))
    assert checkpoints, "the killed job left no checkpoint"

    res = run_snakemake("--cores", "1", "--config", "profile=smoke", "--", FINAL, cwd=tree)
    assert res.returncode == 0, res.stderr[-3000:]
    assert f"resuming from {CHAIN}/model.resume/checkpoint-" in (tree / CHAIN / "sft.log").read_text()
    assert not resume.exists()
    done, _ = request.getfixturevalue("smoke_table1")   # the uninterrupted run
    # the same dataset files, byte for byte
    data, first_data = _files(tree, "data/**/*.*"), _files(done, "data/**/*.*")
    assert data.keys() == first_data.keys() and len(data) > 10
    differ = [k for k in data if data[k].read_bytes() != first_data[k].read_bytes()]
    assert differ == [], differ
    # the same weights, stage by stage (tower, LM, Step I, SFT, RFT, MoEFT)
    models = _files(tree, "*.safetensors")
    first_models = _files(done, "*.safetensors")
    assert len(models) >= 6 and models.keys() <= first_models.keys()
    for key, path in models.items():
        a, b = _tensors(path.parent), _tensors(first_models[key].parent)
        assert a.keys() == b.keys() and all((a[k] == b[k]).all() for k in a), key
    rerun = json.loads((tree / FINAL).read_text())
    assert _results(rerun) == _results(json.loads((done / FINAL).read_text()))
