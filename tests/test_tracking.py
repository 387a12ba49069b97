import pytest

from socialnav_moe import tracking


@pytest.fixture()
def store(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    tracking.init_store(["smoke"])
    return tmp_path


def test_one_run_per_job_with_tags_params_and_metrics(store):
    import mlflow

    params = {"recipe": {"slm": "phi", "moe": {"experts": 4}}, "lr": 1e-3}
    with tracking.run("sft", "smoke", params=params, recipe="phi-siglip/x", seed=0) as ml:
        for step, loss in enumerate([3.0, 2.0, 1.5]):
            ml.log_metric("loss", loss, step=step)
    with tracking.run("align", "smoke"):
        pass
    mlflow.set_tracking_uri(tracking.tracking_uri())
    runs = mlflow.search_runs(experiment_names=["socialnav-moe-smoke"])
    assert len(runs) == 2
    sft = runs[runs["tags.rule"] == "sft"].iloc[0]
    assert sft["tags.recipe"] == "phi-siglip/x" and sft["tags.seed"] == "0"
    assert sft["params.recipe.moe.experts"] == "4"
    assert sft["metrics.loss"] == 1.5
    assert sft["tags.git_commit"]
    history = mlflow.tracking.MlflowClient().get_metric_history(sft["run_id"], "loss")
    assert [m.value for m in history] == [3.0, 2.0, 1.5]


def test_init_store_is_idempotent(store):
    tracking.init_store(["smoke", "tiny"])
    tracking.init_store(["smoke", "tiny"])
    import mlflow
    names = {e.name for e in mlflow.search_experiments()}
    assert {"socialnav-moe-smoke", "socialnav-moe-tiny"} <= names
