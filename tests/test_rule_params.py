"""A changed setting reruns the stage that reads it and what depends on it, and nothing else.

Each rule carries the config it reads as ``params`` (``stage_params`` in workflow/rules/common.smk),
so Snakemake's params trigger sees the change. One smoke build of Table I and the dataset report,
then, for one setting of each stage kind, a dry run with that setting changed in config.yaml."""

import copy
import re
from pathlib import Path

import pytest
import yaml
from conftest import run_snakemake

from socialnav_moe.checkout import SMOKE_TARGETS

ROOT = Path(__file__).resolve().parents[1]
TARGETS = SMOKE_TARGETS
SMOKE = "profiles.smoke"

# What runs downstream of each stage for the targets (final recipe: phi-siglip, gspo-ssr, e4k1):
# Table I lists the final recipe's alignment-only, SFT-only and blank-image evaluations too.
TABLE = {"report_table", "table1"}
EVALUATE = {"evaluate_moe", "evaluate_blank", "evaluate_sft", "evaluate_align"}
MOE = {"moeft", "evaluate_moe", "evaluate_blank"} | TABLE
RFT = {"rft"} | MOE
SFT = {"sft", "evaluate_sft"} | RFT
ALIGN = {"align", "evaluate_align"} | SFT
PRETRAIN = {"pretrain_vision"} | ALIGN
LM = {"pretrain_lm"} | ALIGN
AUGMENT = {"augment", "tokenizer", "report_data"} | LM

# (dotted config path, new value, the rules that read it (rerun for their params), every rule
# that would run: those and what depends on them).
CASES = [
    (f"{SMOKE}.train.moeft.lr", 1.0e-3, {"moeft"}, MOE),
    (f"{SMOKE}.train.moeft.renormalize", True, {"moeft"}, MOE),
    (f"{SMOKE}.train.rft.beta", 0.08, {"rft"}, RFT),
    (f"{SMOKE}.train.sft.lr", 1.0e-3, {"sft"}, SFT),
    (f"{SMOKE}.train.align.lr", 2.0e-3, {"align"}, ALIGN),
    (f"{SMOKE}.train.pretrain_lm.lr", 1.0e-3, {"pretrain_lm"}, LM),
    (f"{SMOKE}.model.text.hidden", 32, {"pretrain_lm", "align"}, LM),
    (f"{SMOKE}.model.text.vocab_size", 600, {"tokenizer", "pretrain_lm", "align"}, {"tokenizer"} | LM),
    (f"{SMOKE}.model.vision.hidden", 48, {"pretrain_vision", "align"}, PRETRAIN),
    (f"{SMOKE}.pretrain_vision.lr", 1.0e-3, {"pretrain_vision"}, PRETRAIN),
    (f"{SMOKE}.augment.seed", 18, {"augment", "report_data"}, AUGMENT),
    (f"{SMOKE}.augment.copies", 2, {"augment"}, AUGMENT),
    (f"{SMOKE}.data.seed", 1010, {"synth"}, {"synth"} | PRETRAIN | AUGMENT),
    # smoke has no eval block: BERTScore takes the SSR scorer's layer, its baseline too
    (f"{SMOKE}.metrics.ssr_layers", 5, {"rft", "bertscore_baseline"} | EVALUATE,
     {"bertscore_baseline"} | RFT | EVALUATE | TABLE),
    (f"{SMOKE}.eval", {"horizon_s": 3.0}, EVALUATE, EVALUATE | TABLE),
    (f"{SMOKE}.eval", {"baseline_pairs": 500}, {"bertscore_baseline"} | EVALUATE,
     {"bertscore_baseline"} | EVALUATE | TABLE),
    ("action_question", ["what should the robot do( next)?", "where should the robot go"],
     {"pretrain_vision", "sft", "rft", "moeft"} | EVALUATE, PRETRAIN),
    # another profile's settings, and a table the targets do not build: nothing
    ("profiles.tiny.train.moeft.lr", 1.0e-3, set(), set()),
    ("profiles.tiny.data.seed", 7, set(), set()),
    ("ablations.table4_topk", [{"rft": "none", "moe": {"experts": 2, "top_k": 1}}], set(), set()),
]


snakemake = run_snakemake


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
    """rule -> the reasons a dry run gives for its jobs (one each: an upstream job's updated
    output hides a job's own changed params)."""
    reasons: dict[str, set[str]] = {}
    for block in re.split(r"\n(?=(?:local)?rule \S+:)", out):
        m = re.match(r"(?:local)?rule (\S+):", block)
        r = re.search(r"^\s*reason: (.*)$", block, re.M)
        if m and r:
            reasons.setdefault(m.group(1), set()).add(r.group(1))
    return reasons


def params_changed(tree: Path) -> set[str]:
    """The rules with an output whose recorded params differ from the config's (``--summary``
    checks every job's params, whatever runs upstream of it)."""
    res = snakemake("--summary", "--config", "profile=smoke", "--", *TARGETS, cwd=tree)
    assert res.returncode == 0, (res.stdout + res.stderr)[-3000:]
    rows = [line.split("\t") for line in res.stdout.splitlines() if line.count("\t") >= 5]
    header = rows[0]
    rule, status = header.index("rule"), header.index("status")
    return {row[rule] for row in rows[1:] if row[status] == "params changed"}


def set_path(cfg: dict, path: str, value) -> None:
    *parents, last = path.split(".")
    node = cfg
    for key in parents:
        node = node[key]
    node[last] = value


@pytest.fixture(scope="module")
def built(smoke_table1, tmp_path_factory):
    """A copy of the session's smoke tree (Table I and the dataset report built, Snakemake's
    records and the files' times kept), whose config these tests edit: other tests read the
    session's tree meanwhile."""
    import shutil

    tree = tmp_path_factory.mktemp("rule-params") / "tree"
    shutil.copytree(smoke_table1[0], tree, symlinks=True)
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
    # the same settings written another way (re-dumped, no comments; another default profile)
    edit_config("profile", "tiny")
    assert dry_run(built)[0] == set()


def check_case(built, edit_config, key, value, readers, expected) -> None:
    """One setting changed: the rules that rerun, which of them for their params, and why."""
    edit_config(key, value)
    rules, out = dry_run(built)
    assert rules == expected, (sorted(rules - expected), sorted(expected - rules))
    # the stages that read the setting rerun for their params, the others for their inputs
    assert params_changed(built) == readers
    reasons = job_reasons(out)
    assert set(reasons) == rules
    for rule, why in reasons.items():
        assert all(("Params have changed" in w and rule in readers) or "input" in w.lower()
                   for w in why), (rule, why)


@pytest.mark.slow
@pytest.mark.parametrize("key, value, readers, expected", CASES, ids=[c[0] for c in CASES])
def test_changed_setting_reruns_its_stage_and_dependants(built, edit_config, key, value, readers, expected):
    check_case(built, edit_config, key, value, readers, expected)
