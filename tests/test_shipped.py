"""The shipped foundation (socialnav_moe.shipped): a manifest whose settings and digests match is
used, anything else rebuilds; and the workflow passes ``--shipped`` exactly where it matches."""

import json
import re
import shlex
import shutil
from pathlib import Path

import pytest
from conftest import run_snakemake

from socialnav_moe import cli, shipped
from socialnav_moe.checkout import copy_workflow
from socialnav_moe.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
SETTINGS = {"align": {"profiles.smoke.train.align": {"lr": 0.001}}, "synth": {"profiles.smoke.data": {"seed": 1}}}


def _results(tmp_path) -> Path:
    res = tmp_path / "results"
    (res / "phi-siglip/align/model").mkdir(parents=True)
    (res / "phi-siglip/align/model/model.safetensors").write_bytes(b"weights")
    (res / "phi-siglip/align/model/config.json").write_text("{}")
    (res / "phi-siglip/align/model/.snakemake_timestamp").write_text("")
    (res / "checks").mkdir()
    (res / "checks/visibility.json").write_text('{"facts": {}}')
    return res


def _ship(tmp_path) -> tuple[Path, dict]:
    root = tmp_path / "foundation"
    arts = {"phi-siglip/align/model": {"rule": "align", "settings": SETTINGS},
            "checks/visibility.json": {"rule": "check_visibility", "settings": {}}}
    return root, shipped.pack(_results(tmp_path), root, arts, "abc123", "make foundation")


def test_a_matching_manifest_is_used_and_its_files_are_copied(tmp_path):
    root, manifest = _ship(tmp_path)
    entry = manifest["artifacts"]["phi-siglip/align/model"]
    assert set(entry["files"]) == {"model.safetensors", "config.json"}      # not Snakemake's marker
    assert entry["files"]["model.safetensors"] == shipped.sha256(tmp_path / "results/phi-siglip/align/model/model.safetensors")
    assert shipped.load_manifest(root) == manifest and manifest["commit"] == "abc123"
    assert shipped.problem(root, manifest, "phi-siglip/align/model", SETTINGS) is None
    assert shipped.problem(root, manifest, "checks/visibility.json", {}) is None
    out = tmp_path / "copy"
    assert shipped.unpack(root / "phi-siglip/align/model", out) == ["config.json", "model.safetensors"]
    assert (out / "model.safetensors").read_bytes() == b"weights"
    shipped.unpack(root / "checks/visibility.json", tmp_path / "v.json")
    assert (tmp_path / "v.json").read_text() == '{"facts": {}}'


def test_a_changed_setting_a_missing_or_an_edited_file_is_not_used(tmp_path):
    root, manifest = _ship(tmp_path)
    stale = {**SETTINGS, "align": {"profiles.smoke.train.align": {"lr": 0.002}}}
    assert shipped.problem(root, manifest, "phi-siglip/align/model", stale) == "settings changed (align)"
    assert shipped.problem(root, manifest, "qwen-siglip/align/model", SETTINGS) == "not in the manifest"
    assert shipped.problem(tmp_path / "none", None, "x", {}).startswith("no ")
    (root / "phi-siglip/align/model/model.safetensors").write_bytes(b"other")
    assert "differs from its manifest digest" in shipped.problem(root, manifest, "phi-siglip/align/model", SETTINGS)
    with pytest.raises(InputError, match="files differ from the manifest: model.safetensors"):
        shipped.unpack(root / "phi-siglip/align/model", tmp_path / "copy")
    assert not (tmp_path / "copy").exists()
    (root / "phi-siglip/align/model/config.json").unlink()
    assert "config.json is missing" in shipped.problem(root, manifest, "phi-siglip/align/model", SETTINGS)


def test_a_foundation_is_shipped_whole(tmp_path):
    with pytest.raises(InputError, match="not built"):
        shipped.pack(tmp_path / "results", tmp_path / "f", {"tokenizer": {"rule": "tokenizer", "settings": {}}}, "c", "m")
    assert not (tmp_path / "f").exists()
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "manifest.json").write_text("[]")
    with pytest.raises(InputError, match="no artifacts"):
        shipped.load_manifest(tmp_path / "bad")


def test_the_cli_copies_a_shipped_output_instead_of_running(tmp_path):
    root, _ = _ship(tmp_path)
    out = tmp_path / "vis.json"
    assert cli.main(["check-visibility", "--config", str(ROOT / "config.yaml"), "--profile", "smoke",
                     "--shipped", str(root / "checks/visibility.json"), "--out", str(out)]) == 0
    assert out.read_text() == '{"facts": {}}'


def _printed_artifacts(tree: Path) -> dict:
    """The artifacts (and their settings) the workflow would ship: from ship_foundation's command."""
    res = run_snakemake("-n", "-p", "--forceall", "--config", "profile=smoke", "--", "foundation/smoke/manifest.json",
                        cwd=tree)
    assert res.returncode == 0, res.stderr[-2000:]
    words = shlex.split(next(x for x in res.stdout.splitlines() if "ship-foundation" in x))
    return json.loads(words[words.index("--artifacts") + 1])


def _shipped_rules(tree: Path, *config) -> tuple[set[str], str]:
    """The rules of a dry run of Table I that copy their output from the shipped foundation."""
    res = run_snakemake("-n", "-p", "--config", "profile=smoke", *config, "--", "table1", cwd=tree)
    assert res.returncode == 0, res.stderr[-2000:]
    rules = set(re.findall(r"socialnav_moe (\S+) .*--shipped ", res.stdout))
    return rules, res.stderr


def test_the_workflow_takes_what_matches_and_builds_the_rest(tmp_path):
    tree = tmp_path / "w"
    tree.mkdir()
    copy_workflow(ROOT, tree)
    arts = _printed_artifacts(tree)
    assert {"tokenizer", "siglip/pretrain_vision", "phi/pretrain_lm", "phi-siglip/align/model"} <= set(arts)
    assert set(arts["phi-siglip/align/model"]["settings"]) == {"synth", "augment", "tokenizer", "pretrain_vision",
                                                               "pretrain_lm", "align"}
    results = tmp_path / "built"
    for name in arts:                                   # stand-in files: the test builds nothing
        (results / name).mkdir(parents=True)
        (results / name / "model.safetensors").write_bytes(name.encode())
    shipped.pack(results, tree / "foundation/smoke", arts, "c", "m")
    rules, _ = _shipped_rules(tree)
    assert rules == {"tokenizer", "pretrain-vision", "pretrain-lm", "align"}
    # a changed Step I setting: Step I is built, what it does not depend on is still shipped
    rules, err = _shipped_rules(tree, "shipped_foundation=true")
    assert rules == {"tokenizer", "pretrain-vision", "pretrain-lm", "align"}
    cfg = (tree / "config.yaml").read_text()
    (tree / "config.yaml").write_text(cfg.replace("align: {epochs: 1, lr: 1.0e-3, batch_size: 16, max_samples: 400",
                                                  "align: {epochs: 1, lr: 2.0e-3, batch_size: 16, max_samples: 400", 1))
    rules, err = _shipped_rules(tree)
    assert rules == {"tokenizer", "pretrain-vision", "pretrain-lm"}
    assert "phi-siglip/align/model not used, built instead: settings changed (align)" in err
    (tree / "config.yaml").write_text(cfg)
    shutil.rmtree(tree / "foundation/smoke/siglip/pretrain_vision")
    rules, err = _shipped_rules(tree)
    assert rules == {"tokenizer", "pretrain-lm", "align"} and "pretrain_vision/model.safetensors is missing" in err
    assert _shipped_rules(tree, "shipped_foundation=false")[0] == set()


@pytest.mark.slow
@pytest.mark.skipif(not __import__("os").environ.get("SLOW_CHECKS"),
                    reason="builds the smoke foundation twice (about 4 minutes); .ci/run sets SLOW_CHECKS=1")
def test_a_rebuilt_foundation_is_byte_identical_to_a_fresh_one(tmp_path):
    """`make foundation`'s target, run in two fresh copies: every shipped file has the same bytes."""
    manifests = []
    for name in ("a", "b"):
        tree = tmp_path / name
        tree.mkdir()
        copy_workflow(ROOT, tree)
        res = run_snakemake("--cores", "2", "--forceall", "--config", "profile=smoke", "shipped_foundation=false",
                            "--", "foundation/smoke/manifest.json", cwd=tree)
        assert res.returncode == 0, res.stderr[-3000:]
        manifests.append(shipped.load_manifest(tree / "foundation/smoke"))
    a, b = ({k: v["files"] for k, v in m["artifacts"].items()} for m in manifests)
    assert a == b and len(a) == 10 and all(a.values())


def test_the_committed_tiny_foundation_matches_the_config(tmp_path):
    """The DAG takes every artifact of ``foundation/tiny`` as it is committed: a setting changed
    without rebuilding the foundation (``make foundation``) fails here, not in a 45-minute run."""
    manifest = shipped.load_manifest(ROOT / "foundation/tiny")
    assert manifest is not None, "foundation/tiny/manifest.json is missing"
    tree = tmp_path / "w"
    tree.mkdir()
    copy_workflow(ROOT, tree)
    shutil.copytree(ROOT / "foundation/tiny", tree / "foundation/tiny")
    targets = [f"results/tiny/{name}" for name in manifest["artifacts"]]
    res = run_snakemake("-n", "-p", "--config", "profile=tiny", "--", *targets, cwd=tree)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "not used, built instead" not in res.stderr, res.stderr[-2000:]
    commands = [line for line in res.stdout.splitlines() if "-m socialnav_moe " in line]
    for name in manifest["artifacts"]:                # only the data (synth, augment) is built
        line = next(c for c in commands if f"--out results/tiny/{name} " in c)
        assert f" --shipped foundation/tiny/{name} " in line, line
