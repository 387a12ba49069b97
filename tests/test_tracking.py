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


def test_a_run_spans_the_job_from_its_process_start(store):
    """A stage opens its run at the end of its work: the run's start is the job's (``cli.main``
    marks it), so MLflow's duration is the job's, not that of the logging block."""
    import subprocess
    import sys
    import time

    import mlflow

    code = ("import time; from socialnav_moe import tracking; tracking.mark_job_start(); time.sleep(1.5)\n"
            "with tracking.run('sft', 'smoke'): pass")
    t0 = time.time()
    subprocess.run([sys.executable, "-c", code], check=True, cwd=store)
    mlflow.set_tracking_uri(tracking.tracking_uri())
    run = mlflow.search_runs(experiment_names=["socialnav-moe-smoke"]).iloc[0]
    seconds = (run["end_time"] - run["start_time"]).total_seconds()
    assert seconds >= 1.5 and run["start_time"].timestamp() <= t0 + 1.0 and run["status"] == "FINISHED"
    assert run["tags.mlflow.runName"] == "sft" and run["tags.rule"] == "sft"


def test_init_store_is_idempotent(store):
    tracking.init_store(["smoke", "tiny"])
    tracking.init_store(["smoke", "tiny"])
    import mlflow
    names = {e.name for e in mlflow.search_experiments()}
    assert {"socialnav-moe-smoke", "socialnav-moe-tiny"} <= names


def test_experiments_open_on_their_runs_and_a_chain_filters_with_one_tag(store):
    import mlflow

    tracking.init_store(["tiny"])
    exp = mlflow.get_experiment_by_name("socialnav-moe-tiny")
    assert exp.tags["mlflow.experimentKind"] == "custom_model_development"
    chain = "phi-siglip/frozen-multi-augmented"
    for rule, recipe in [("align", "phi-siglip/align"), ("sft", chain), ("rft", f"{chain}/gspo-ssr"),
                         ("moeft", f"{chain}/gspo-ssr/moe-e4k1"), ("sft", "qwen-siglip/frozen-multi-augmented")]:
        with tracking.run(rule, "tiny", recipe=recipe, seed=0):
            pass
    runs = mlflow.search_runs(experiment_names=["socialnav-moe-tiny"], filter_string=f"tags.chain = '{chain}'")
    assert sorted(runs["tags.rule"]) == ["moeft", "rft", "sft"]
    runs = mlflow.search_runs(experiment_names=["socialnav-moe-tiny"], filter_string="tags.backbone = 'phi-siglip'")
    assert sorted(runs["tags.rule"]) == ["align", "moeft", "rft", "sft"]


def test_an_experiment_made_before_the_tag_gets_it(store):
    import mlflow

    mlflow.set_tracking_uri(tracking.tracking_uri())
    mlflow.create_experiment("socialnav-moe-paper")
    tracking.init_store(["paper"])
    assert mlflow.get_experiment_by_name("socialnav-moe-paper").tags["mlflow.experimentKind"] == \
        "custom_model_development"


def test_a_dirty_report_names_the_files_that_differed(monkeypatch):
    from socialnav_moe.report.assemble import commit_text

    monkeypatch.setattr(tracking, "_git_state", lambda: ("abc123", ()))
    assert commit_text() == "abc123"
    monkeypatch.setattr(tracking, "_git_state", lambda: ("abc123", ("config.yaml", "src/x.py")))
    assert commit_text() == "abc123-dirty (tracked files that differed: config.yaml, src/x.py)"
    many = tuple(f"f{i}.py" for i in range(12))
    monkeypatch.setattr(tracking, "_git_state", lambda: ("abc123", many))
    assert commit_text(limit=10).endswith("f9.py, and 2 more)")


def test_artifacts_lie_beside_a_sqlite_store_never_under_the_working_directory(tmp_path):
    db = tmp_path / "store" / "mlflow.db"
    assert tracking.artifact_location(f"sqlite:///{db}") == (tmp_path / "store" / "mlartifacts").as_uri()
    assert tracking.artifact_location("http://tracking.example:5000") is None


def _writer(args) -> None:
    """One process of the stress test: 20 runs, the last one failing inside its job."""
    uri, worker = args
    import os

    os.environ["MLFLOW_TRACKING_URI"] = uri
    from socialnav_moe import tracking as tr

    for i in range(20):
        try:
            with tr.run("stress", "smoke", params={"worker": worker, "i": i}) as ml:
                ml.log_metric("value", worker * 100 + i)
                if i == 19:
                    raise RuntimeError("the job fails")
        except RuntimeError:
            pass


@pytest.mark.slow
def test_eight_processes_writing_one_store_lose_no_run(tmp_path, monkeypatch):
    """8 processes x 20 runs into one fresh SQLite store (created once, as the workflow's
    mlflow_store rule does): all 160 runs are there, a failed job's run is FAILED, none RUNNING."""
    import multiprocessing

    import mlflow

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    tracking.init_store(["smoke"])
    with multiprocessing.get_context("spawn").Pool(8) as pool:
        pool.map(_writer, [(uri, w) for w in range(8)])
    mlflow.set_tracking_uri(uri)
    runs = mlflow.search_runs(experiment_names=[tracking.experiment_name("smoke")],
                              max_results=1000)
    assert len(runs) == 160
    assert sorted(runs["metrics.value"].astype(int)) == [w * 100 + i for w in range(8) for i in range(20)]
    status = runs.set_index("metrics.value")["status"]
    assert (status[[w * 100 + 19 for w in range(8)]] == "FAILED").all()
    assert set(status) == {"FINISHED", "FAILED"}


def test_the_commit_is_clean_when_only_run_outputs_differ(tmp_path, monkeypatch):
    """A rewritten report or benchmark result leaves the stamp clean; a changed source file
    makes it ``-dirty`` and is named."""
    import subprocess

    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    for name in ("src/a.py", "reports/tiny/index.html", "benchmarks/results/x.json"):
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / name).write_text("one\n")
    git("init", "-q")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "x")
    monkeypatch.chdir(tmp_path / "reports")  # a job may run anywhere in the checkout
    for name in ("reports/tiny/index.html", "benchmarks/results/x.json"):
        (tmp_path / name).write_text("two\n")
    tracking._git_state.cache_clear()
    assert not tracking.git_commit().endswith("-dirty") and tracking.git_changed_files() == ()
    (tmp_path / "src/a.py").write_text("two\n")
    tracking._git_state.cache_clear()
    try:
        assert tracking.git_commit().endswith("-dirty") and tracking.git_changed_files() == ("src/a.py",)
    finally:
        tracking._git_state.cache_clear()
