"""Two processes of one training stage (issue 15 item 3), as ``accelerate launch`` starts them on a
multi-GPU node (``torchrun`` underneath), here on the CPU with the gloo backend: the SFT trains
through DistributedDataParallel, rank 0 alone saves the model and opens the MLflow run, the other
rank writes nothing, and the checkpoints of both ranks go to one resume folder that is gone when
the model is saved."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

torch = pytest.importorskip("torch")

from conftest import CONFIG  # noqa: E402


def test_two_process_sft_saves_once_and_logs_one_run(stage_env, tmp_path):
    import mlflow

    from socialnav_moe.model.weights import load, read_state_dict

    cfg = yaml.safe_load(Path(CONFIG).read_text())
    cfg["profiles"]["smoke"]["train"]["sft"]["checkpoint_steps"] = 2
    config = tmp_path / "config.yaml"
    config.write_text(yaml.safe_dump(cfg))
    store = f"sqlite:///{tmp_path / 'mlflow.db'}"
    out = tmp_path / "sft"
    env = {**os.environ, "MLFLOW_TRACKING_URI": store, "OMP_NUM_THREADS": "1"}
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "socialnav_moe", "sft", "--config", str(config), "--profile", "smoke",
           "--init", str(stage_env["align"]), "--data", str(stage_env["data"]), "--turns", "multi",
           "--vision-frozen", "true", "--seed", "0", "--out", str(out), "--max-steps", "4",
           "--recipe", "test/ddp"]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert res.returncode == 0, res.stderr[-3000:]
    finished = [line for line in res.stderr.splitlines() if line.startswith("sft: ")]
    assert len(finished) == 2                                   # both ranks ran the stage ...
    assert not (tmp_path / "sft.resume").exists()               # checkpoints, then cleaned up
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".sft")]  # no temporary left
    load(out)                                                   # ... one complete model
    init, saved = read_state_dict(stage_env["align"]), read_state_dict(out)
    assert any(not torch.equal(saved[k], init[k]) for k in saved if "language_model" in k)
    mlflow.set_tracking_uri(store)
    runs = mlflow.search_runs(search_all_experiments=True, filter_string="tags.rule = 'sft'")
    assert len(runs) == 1 and runs.iloc[0]["status"] == "FINISHED"
    losses = mlflow.tracking.MlflowClient().get_metric_history(runs.iloc[0]["run_id"], "loss")
    assert sorted(m.step for m in losses) == [1, 2, 3, 4]
