"""A changed setting reruns the stage that reads it and what depends on it, and nothing else.

Each rule carries the config it reads as ``params`` (``stage_params`` in workflow/rules/common.smk),
so Snakemake's params trigger sees the change. One smoke build of Table I and the dataset report,
then, for one setting of each stage kind, a dry run with that setting changed in config.yaml."""

import copy
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
SNAKEMAKE = [sys.executable, "-m", "snakemake", "--nolock"]
TARGETS = ["table1", "reports/smoke/tables/dataset_stats.csv"]
SMOKE = "profiles.smoke"

# What runs downstream of each stage for the targets (final recipe: phi-siglip, gspo-ssr, e4k1).
TABLE = {"report_table", "table1"}
MOE = {"moeft", "evaluate_moe", "evaluate_blank"} | TABLE
RFT = {"rft"} | MOE
SFT = {"sft", "evaluate_sft"} | RFT
ALIGN = {"align", "evaluate_align"} | SFT
PRETRAIN = {"pretrain_vision"} | ALIGN
AUGMENT = {"augment", "tokenizer", "report_data"} | ALIGN
EVALUATE = {"evaluate_moe", "evaluate_blank", "evaluate_sft", "evaluate_align"} | TABLE

# (dotted config path, new value, the rules whose jobs would run); the changed stage(s) first.
CASES = [
    (f"{SMOKE}.train.moeft.lr", 1.0e-3, MOE),
    (f"{SMOKE}.train.moeft.renormalize", True, MOE),
    (f"{SMOKE}.train.rft.beta", 0.08, RFT),
    (f"{SMOKE}.train.sft.lr", 1.0e-3, SFT),
    (f"{SMOKE}.train.align.lr", 2.0e-3, ALIGN),
    (f"{SMOKE}.model.text.hidden", 32, ALIGN),
    (f"{SMOKE}.model.text.vocab_size", 600, {"tokenizer"} | ALIGN),
    (f"{SMOKE}.model.vision.hidden", 48, PRETRAIN),
    (f"{SMOKE}.pretrain_vision.lr", 1.0e-3, PRETRAIN),
    (f"{SMOKE}.augment.seed", 18, AUGMENT),
    (f"{SMOKE}.data.seed", 1010, {"synth"} | PRETRAIN | AUGMENT),
    (f"{SMOKE}.metrics.ssr_layers", 5, RFT | EVALUATE),
    (f"{SMOKE}.eval", {"horizon_s": 3.0}, EVALUATE),
    ("action_question", ["what should the robot do( next)?", "where should the robot go"],
     {"pretrain_vision", "sft", "rft", "moeft"} | PRETRAIN | EVALUATE),
    # another profile's settings, and a table the targets do not build: nothing
    ("profiles.tiny.train.moeft.lr", 1.0e-3, set()),
    ("profiles.tiny.data.seed", 7, set()),
    ("ablations.table4_topk", [{"rft": "none", "moe": {"experts": 2, "top_k": 1}}], set()),
]


def snakemake(*args, cwd):
    # the workflow's own store (results/mlflow.db), whatever another test left in the environment
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    return subprocess.run([*SNAKEMAKE, *args], cwd=cwd, capture_output=True, text=True,
                          timeout=900, env=env)


def dry_run(tree: Path) -> tuple[set[str], str]:
    """The rules of the jobs a dry run of the targets lists, and its output."""
    res = snakemake("-n", "--config", "profile=smoke", "--", *TARGETS, cwd=tree)
    out = res.stdout + res.stderr
    assert res.returncode == 0, out[-3000:]
    if "Nothing to be done" in out:
        return set(), out
    lines = out.split("Job stats:")[1].splitlines()
    rules = set()
    for line in lines[3:]:
        parts = line.split()
        if len(parts) != 2 or parts[0] == "total":
            break
        rules.add(parts[0])
    return rules, out


def job_reasons(out: str) -> dict[str, set[str]]:
    """rule -> the reasons the dry run gives for its jobs."""
    reasons: dict[str, set[str]] = {}
    for block in re.split(r"\n(?=(?:local)?rule \S+:)", out):
        m = re.match(r"(?:local)?rule (\S+):", block)
        r = re.search(r"^\s*reason: (.*)$", block, re.M)
        if m and r:
            reasons.setdefault(m.group(1), set()).add(r.group(1))
    return reasons


def set_path(cfg: dict, path: str, value) -> None:
    *parents, last = path.split(".")
    node = cfg
    for key in parents:
        node = node[key]
    node[last] = value


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """A tmp copy of the workflow with the smoke Table I and dataset report built."""
    tree = tmp_path_factory.mktemp("params")
    for name in ("Snakefile", "config.yaml", "workflow"):
        src = ROOT / name
        (shutil.copytree if src.is_dir() else shutil.copy)(src, tree / name)
    res = snakemake("--cores", "2", "--config", "profile=smoke", "--", *TARGETS, cwd=tree)
    assert res.returncode == 0, res.stderr[-3000:]
    return tree


@pytest.fixture
def edit_config(built):
    """Rewrite the tree's config.yaml with one setting changed; restored afterwards."""
    path = built / "config.yaml"
    original = path.read_text(encoding="utf-8")

    def edit(key: str, value) -> None:
        cfg = yaml.safe_load(original)
        set_path(cfg, key, copy.deepcopy(value))
        path.write_text(yaml.safe_dump(cfg, sort_keys=False), encoding="utf-8")

    yield edit
    path.write_text(original, encoding="utf-8")


@pytest.mark.slow
def test_unchanged_config_reruns_nothing(built, edit_config):
    assert dry_run(built)[0] == set()
    # the same settings written another way (no comments, other key order) are the same settings
    edit_config("profile", "tiny")
    assert dry_run(built)[0] == set()


@pytest.mark.slow
@pytest.mark.parametrize("key, value, expected", CASES, ids=[c[0] for c in CASES])
def test_changed_setting_reruns_its_stage_and_dependants(built, edit_config, key, value, expected):
    edit_config(key, value)
    rules, out = dry_run(built)
    assert rules == expected, (sorted(rules - expected), sorted(expected - rules))
    if not expected:
        return
    reasons = job_reasons(out)
    # the stages that read the setting rerun for their params, the others for their inputs
    changed = {r for r, why in reasons.items() if any("params" in w.lower() for w in why)}
    assert changed, reasons
    assert changed <= expected
    for rule in expected - changed - {"table1"}:
        assert any("input" in w.lower() for w in reasons[rule]), (rule, reasons[rule])
