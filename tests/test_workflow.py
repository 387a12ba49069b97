"""The Snakemake DAG: config validation at load, the dry-run DAG, and the smoke data report."""

import json
import os
import time
from pathlib import Path

import pytest
from conftest import run_snakemake
from snei_files import paper_tree, write_image

from socialnav_moe.checkout import SMOKE_TARGETS

ROOT = Path(__file__).resolve().parents[1]


def snakemake(*args, cwd=ROOT):
    return run_snakemake(*args, cwd=cwd, timeout=600)


@pytest.mark.parametrize("override, expected", [
    ("profile=huge", "error: config.yaml:profile: 'huge' is not one of"),
    ("colour=1", "('colour' was unexpected)"),
])
def test_bad_config_stops_with_one_line(override, expected):
    res = snakemake("-n", "--config", override, "--", "reports/all")
    assert res.returncode != 0
    errors = [line for line in res.stderr.splitlines() if line.strip()   # Snakemake's own note:
              and not line.startswith("Using workflow specific profile")]   # profiles/default
    assert len(errors) == 1 and errors[0].startswith("error: ") and expected in errors[0]


@pytest.mark.parametrize("profile", ["smoke", "tiny", "paper"])
def test_dry_run_builds_the_dag(profile, tmp_path):
    """The whole DAG of each profile; the paper's on a stand-in SNEI folder (its annotations
    and images are the import's inputs)."""
    cwd = ROOT
    if profile == "paper":
        paper_tree(tmp_path)
        cwd = tmp_path
    res = snakemake("-n", "--forceall", "--config", f"profile={profile}", "--", "reports/all", cwd=cwd)
    assert res.returncode == 0, res.stderr[-2000:]
    rule = "synth" if profile != "paper" else "import_snei"
    assert rule in res.stdout and "augment" in res.stdout and "report_data" in res.stdout


def test_tiny_runs_the_ablation_tables_with_their_seeds_and_the_final_recipe_with_every_seed():
    from socialnav_moe import config

    cfg = config.load(ROOT / "config.yaml")
    tiny = cfg["profiles"]["tiny"]
    assert set(tiny["table_seeds"]) == set(cfg["ablations"]) - {"table1_efficiency"}
    (k,) = set(tiny["table_seeds"].values())  # every ablation table: the first k seeds
    assert 2 <= k < len(tiny["seeds"])
    res = snakemake("-n", "--forceall", "--config", "profile=tiny", "--", "reports/all")
    assert res.returncode == 0, res.stderr[-2000:]
    counts = job_counts(res.stdout)
    final = config.final_recipe(cfg)
    settings = {(r.backbone, r.sft_setting) for r in config.all_recipes(cfg)}
    # Table I (the final recipe alone) runs every seed; every other SFT setting runs k seeds
    assert counts["sft"] == len(tiny["seeds"]) + k * (len(settings) - 1)
    assert counts["evaluate_blank"] == len(tiny["seeds"]) and counts["pretrain_lm"] == 3
    rfts = {(r.backbone, r.sft_setting, r.rft) for r in config.all_recipes(cfg) if r.rft != "none"}
    assert counts["rft"] == len(tiny["seeds"]) + k * (len(rfts) - (final.rft != "none"))
    assert counts["bertscore_baseline"] == 1  # once for every evaluation
    # the data checks run once for the profile (it has a `checks` block); smoke has none
    assert counts["check_visibility"] == counts["check_stated_facts"] == 1 and "checks" not in cfg["profiles"]["smoke"]
    assert "--checks results/tiny/checks/visibility.json results/tiny/checks/stated_facts.json" in \
        snakemake("-n", "-p", "--forceall", "--config", "profile=tiny", "--",
                  "reports/tiny/tables/dataset_stats.md").stdout


def job_counts(stdout: str) -> dict[str, int]:
    """Snakemake's "Job stats" table: rule -> number of jobs."""
    lines = stdout.split("Job stats:")[1].splitlines()
    counts = {}
    for line in lines[3:]:
        parts = line.split()
        if len(parts) != 2 or parts[0] == "total":
            break
        counts[parts[0]] = int(parts[1])
    return counts


@pytest.mark.slow
def test_smoke_table1_end_to_end_with_one_mlflow_run_per_job(smoke_table1):
    """Every stage of the final recipe, on the smoke profile: data, foundation, SFT, RFT, MoEFT,
    evaluation and Table I, plus the dataset report; then a no-op rerun."""
    tmp_path, res = smoke_table1
    targets = SMOKE_TARGETS
    stats = (tmp_path / "reports/smoke/tables/dataset_stats.csv").read_text().splitlines()
    assert stats[0] == "section,key,train,train_augmented,test,val"
    assert "size,samples,24,48,8,4" in stats
    run = tmp_path / "results/smoke/phi-siglip/frozen-multi-augmented/seed0/sft/gspo-ssr/moe-e4k1"
    metrics = json.loads((run / "metrics.json").read_text())
    assert {"bertscore_f1", "sms", "action_accuracy", "params_active", "fps"} <= set(metrics)
    table = (tmp_path / "reports/smoke/tables/table1_efficiency.md").read_text()
    assert "SocialNav-MoE" in table and "1.709" in table  # the paper's FPS beside ours
    # one MLflow run per job that ran a stage (mlflow_store creates the store, table1 is a target)
    counts = job_counts(res.stdout + res.stderr)
    expected = sum(n for rule, n in counts.items() if rule not in ("mlflow_store", "table1"))
    import mlflow
    mlflow.set_tracking_uri(f"sqlite:///{tmp_path / 'results/mlflow.db'}")
    runs = mlflow.search_runs(experiment_names=["socialnav-moe-smoke"])
    assert len(runs) == expected, (counts, sorted(runs["tags.rule"]))
    # the evaluate_<stage> rules all run the `evaluate` stage
    rules = {r.split("_")[0] if r.startswith("evaluate_") else r for r in counts}
    assert set(runs["tags.rule"]) == rules - {"mlflow_store", "table1"}
    assert (runs["status"] == "FINISHED").all() and runs["tags.git_commit"].notna().all()
    # a second run has nothing to do
    res = snakemake("--cores", "2", "--config", "profile=smoke", "-n", "--", *targets, cwd=tmp_path)
    assert "Nothing to be done" in res.stdout + res.stderr


def _rules_to_run(stdout: str) -> set[str]:
    return set(job_counts(stdout)) if "Job stats:" in stdout else set()


def _jobs(stdout: str) -> list[dict]:
    """Each job of a dry run's listing: its rule, resources line and shell command."""
    jobs = []
    for line in stdout.splitlines():
        if line.startswith(("rule ", "localrule ")) and line.endswith(":"):
            jobs.append({"rule": line.split()[1].rstrip(":"), "local": line.startswith("local"),
                         "resources": {}, "shell": ""})
        elif jobs and line.strip().startswith("resources:"):
            pairs = (p.split("=", 1) for p in line.split(":", 1)[1].split(", "))
            jobs[-1]["resources"] = {k.strip(): v for k, v in pairs}
        elif jobs and line.startswith("Shell command:"):
            jobs[-1]["shell"] = line
    return jobs


GPU_RULES = {"align", "sft", "rft", "moeft", "evaluate_moe", "evaluate_sft", "evaluate_align",
             "evaluate_blank"}


def test_slurm_dry_run_asks_gpus_for_the_gpu_rules_only(tmp_path):
    """The paper profile on a stand-in SNEI folder, dry-run through the SLURM executor with
    profiles/slurm: GPU rules ask for a GPU, the GPU partition and their threads, CPU rules ask
    for no GPU, and every job gets the config's memory and runtime (issue 15, item 4)."""
    paper_tree(tmp_path)
    res = snakemake("-n", "-p", "--executor", "slurm", "--workflow-profile", "profiles/slurm",
                    "--config", "profile=paper", "--", "reports/all", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    jobs = [j for j in _jobs(res.stdout) if j["rule"] not in ("mlflow_store", "reports_all")]
    rules = {j["rule"] for j in jobs}
    assert GPU_RULES <= rules and {"import_snei", "augment", "report_table", "report_page"} <= rules
    from socialnav_moe import config
    from socialnav_moe.settings import profile_settings

    paper = profile_settings(config.load(tmp_path / "config.yaml"), "paper")
    for job in jobs:
        res_ = job["resources"]
        group = ("evaluate" if job["rule"].startswith("evaluate_") else
                 "report" if job["rule"].startswith(("report", "bertscore_baseline")) else job["rule"])
        want = paper.job(group)
        if job["rule"] in GPU_RULES:
            assert res_["gpu"] == str(want.gpu) == "1" and res_["slurm_partition"] == "<gpu-partition>", job
            assert f"OMP_NUM_THREADS={want.threads} exec" in job["shell"], job["shell"][:80]
        else:
            assert "gpu" not in res_ and res_["slurm_partition"] == "<cpu-partition>", job
        assert res_["mem_mb"] == str(want.mem_mb) and res_["runtime"] == str(want.runtime), job


def test_a_multi_gpu_stage_launches_one_process_per_gpu(tmp_path):
    """sft asking for 4 GPUs with the ZeRO-2 launcher: its job runs ``accelerate launch`` with that
    config and 4 processes; the other stages run plain ``python -m socialnav_moe``; the
    command's prefix (variables, then ``exec``) runs in bash. Both accelerate config files load."""
    import subprocess

    import yaml
    from accelerate.commands.config.config_args import load_config_from_file

    paper_tree(tmp_path)
    cfg = yaml.safe_load((tmp_path / "config.yaml").read_text())
    cfg["profiles"]["paper"]["resources"]["sft"].update(gpu=4, launcher="workflow/accelerate/zero2.yaml")
    (tmp_path / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    res = snakemake("-n", "-p", "--config", "profile=paper", "--", "reports/all", cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-3000:]
    jobs = [j for j in _jobs(res.stdout) if j["shell"]]
    sft = [j for j in jobs if j["rule"] == "sft"]
    launch = (" -m accelerate.commands.launch --config_file workflow/accelerate/zero2.yaml"
              " --num_processes 4 --num_machines 1 -m socialnav_moe sft ")
    assert sft and all(launch in j["shell"] for j in sft), sft[0]["shell"][:300]
    others = [j for j in jobs if j["rule"] in ("align", "rft", "moeft", "evaluate_moe")]
    assert others and all(" -m socialnav_moe " in j["shell"] and "accelerate" not in j["shell"]
                          for j in others)
    prefix = sft[0]["shell"].split(":", 1)[1].split(" exec ", 1)[0]
    out = subprocess.run(["bash", "-c", f"{prefix} exec env"], capture_output=True, text=True)
    assert out.returncode == 0 and "OMP_NUM_THREADS=" in out.stdout
    for name, kind in (("ddp", "MULTI_GPU"), ("zero2", "DEEPSPEED")):
        loaded = load_config_from_file(str(ROOT / "workflow" / "accelerate" / f"{name}.yaml"))
        assert loaded.distributed_type.value == kind
    assert loaded.deepspeed_config["zero_stage"] == 2


def test_the_workflow_lints_clean():
    res = snakemake("--lint", "--config", "profile=paper")
    assert res.returncode == 0 and "Lints for" not in res.stdout + res.stderr, res.stdout[-3000:]


@pytest.mark.slow
def test_editing_the_users_snei_files_reruns_the_import_and_what_reads_it(tmp_path):
    """The paper profile on a stand-in SNEI folder: import it, then edit an image, the
    annotations, or nothing; a dry run lists what would rerun (issue 16, item 6)."""
    snei, records = paper_tree(tmp_path)
    target = "results/paper/data/augmented"
    args = ("--cores", "1", "--config", "profile=paper", "--", target)
    res = snakemake(*args, cwd=tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert _rules_to_run(snakemake("-n", *args, cwd=tmp_path).stdout) == set()

    # Snakemake compares checksums: a file touched (newer, the same bytes) reruns nothing ...
    time.sleep(1)
    os.utime(snei / "snei_llava.json")
    assert _rules_to_run(snakemake("-n", *args, cwd=tmp_path).stdout) == set()
    # ... an edited image reruns the import and the augmentation that reads it
    write_image(snei / "images" / records[0]["image"], color=(1, 2, 3))
    assert _rules_to_run(snakemake("-n", *args, cwd=tmp_path).stdout) == {"import_snei", "augment"}
    assert snakemake(*args, cwd=tmp_path).returncode == 0
    # ... and so do edited annotations
    records[0]["conversations"][1]["value"] += " The floor is wet."
    (snei / "snei_llava.json").write_text(json.dumps(records), encoding="utf-8")
    assert _rules_to_run(snakemake("-n", *args, cwd=tmp_path).stdout) == {"import_snei", "augment"}
