"""The SNEI import (`import-snei`, data/snei_import.py): random and listed test splits, overrides,
and bad input that writes nothing."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import pytest
import yaml
from snei_files import FIXTURE, ROOT, write_image

from socialnav_moe import cli
from socialnav_moe.data import snei


@pytest.fixture
def snei_src(tmp_path):
    """The hand-written LLaVA fixture with its images, and a config pointing at it."""
    src = tmp_path / "SNEI"
    ann = src / "snei_llava.json"
    ann.parent.mkdir()
    shutil.copyfile(FIXTURE, ann)
    for i, rec in enumerate(json.loads(FIXTURE.read_text(encoding="utf-8"))):
        write_image(src / "images" / rec["image"], fmt="JPEG", color=(40 * i, 80, 120))
    cfg = yaml.safe_load((ROOT / "config.yaml").read_text(encoding="utf-8"))

    def make_cfg(**snei_settings) -> Path:
        c = copy.deepcopy(cfg)
        c["profiles"]["paper"]["data"]["snei"] = {
            "annotations": str(ann), "images": str(src / "images"), "n_test": 2,
            "split_seed": 0, "test_ids": None, **snei_settings}
        path = tmp_path / "config.yaml"
        path.write_text(yaml.safe_dump(c), encoding="utf-8")
        return path

    make_cfg.ann, make_cfg.images = ann, src / "images"
    return make_cfg


def run_import(cfg, out, *extra) -> int:
    return cli.main(["import-snei", "--config", str(cfg), "--profile", "paper", "--out", str(out),
                     *extra])


def read_jsonl(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines()]


def test_import_random_split(snei_src, tmp_path, capsys):
    cfg = snei_src()
    out = tmp_path / "data" / "original"
    assert run_import(cfg, out) == 0
    assert "3 train + 2 test" in capsys.readouterr().out
    train, test = read_jsonl(out / "train.jsonl"), read_jsonl(out / "test.jsonl")
    all_ids = [r["id"] for r in json.loads(snei_src.ann.read_text())]
    assert sorted(r["id"] for r in train + test) == sorted(all_ids)
    for part in (train, test):  # original order within each split
        assert [r["id"] for r in part] == [i for i in all_ids if i in {r["id"] for r in part}]
    for r in train + test:
        assert (out / "images" / r["image"]).is_file()
        assert r["meta"]["turn_kinds"].count("action") == 1
        assert r["meta"]["source_id"] == r["id"]
    assert (out / "images" / "campus" / "plaza_003.jpg").is_file()
    by_id = {r["id"]: r for r in train + test}
    assert by_id["snei-001"]["meta"]["turn_kinds"] == ["other", "action", "other"]
    assert by_id["snei-003"]["meta"]["turn_kinds"] == ["other", "action"]
    # the written folder is a valid dataset, and the split is deterministic
    assert len(snei.load_dataset(out / "train.jsonl", out / "images")) == 3
    out2 = tmp_path / "again"
    assert run_import(cfg, out2) == 0
    assert (out2 / "test.jsonl").read_bytes() == (out / "test.jsonl").read_bytes()
    assert (out2 / "train.jsonl").read_bytes() == (out / "train.jsonl").read_bytes()


def test_import_other_seed_other_split(snei_src, tmp_path):
    splits = set()
    for seed in range(6):
        out = tmp_path / f"s{seed}"
        assert run_import(snei_src(split_seed=seed), out) == 0
        splits.add(tuple(r["id"] for r in read_jsonl(out / "test.jsonl")))
    assert len(splits) > 1 and all(len(s) == 2 for s in splits)


def test_import_test_ids(snei_src, tmp_path):
    ids = tmp_path / "test_ids.txt"
    ids.write_text("# held out\nsnei-004\n\nsnei-002\n", encoding="utf-8")
    out = tmp_path / "out"
    assert run_import(snei_src(test_ids=str(ids), n_test=60), out) == 0
    assert [r["id"] for r in read_jsonl(out / "test.jsonl")] == ["snei-002", "snei-004"]
    assert [r["id"] for r in read_jsonl(out / "train.jsonl")] == [
        "snei-001", "snei-003", "snei-005"]
    assert sorted(p.name for p in (out / "images").rglob("*.jpg")) == sorted(
        Path(r["image"]).name for r in json.loads(snei_src.ann.read_text()))


def test_import_unknown_test_id(snei_src, tmp_path, capsys):
    ids = tmp_path / "test_ids.txt"
    ids.write_text("snei-004\nsnei-999\n", encoding="utf-8")
    out = tmp_path / "out"
    assert run_import(snei_src(test_ids=str(ids)), out) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {ids}:line 2: test id 'snei-999'") and err.count("\n") == 1
    assert not out.exists()


def test_import_bad_record_writes_nothing(snei_src, tmp_path, capsys):
    recs = json.loads(snei_src.ann.read_text())
    recs[3]["conversations"][1]["from"] = "human"
    snei_src.ann.write_text(json.dumps(recs), encoding="utf-8")
    out = tmp_path / "out"
    assert run_import(snei_src(), out) == 2
    err = capsys.readouterr().err
    assert err == f"error: {snei_src.ann}:snei-004: turn 2 is from 'human', expected 'gpt'\n"
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.")]  # no temp left


def test_import_missing_image_writes_nothing(snei_src, tmp_path, capsys):
    (snei_src.images / "corridor_005.jpg").unlink()
    out = tmp_path / "out"
    assert run_import(snei_src(), out) == 2
    assert "snei-005: image file not found" in capsys.readouterr().err
    assert not out.exists()


def test_import_n_test_too_large(snei_src, tmp_path, capsys):
    out = tmp_path / "out"
    assert run_import(snei_src(n_test=5), out) == 2
    assert "n_test 5 leaves no training images" in capsys.readouterr().err
    assert not out.exists()


def test_import_overrides_and_synthetic_profile(snei_src, tmp_path, capsys):
    cfg = snei_src(annotations="missing.json", images="missing")
    out = tmp_path / "out"
    assert run_import(cfg, out, "--annotations", str(snei_src.ann),
                      "--images", str(snei_src.images)) == 0
    capsys.readouterr()
    rc = cli.main(["import-snei", "--config", str(cfg), "--profile", "tiny", "--out",
                   str(tmp_path / "o2")])
    assert rc == 2 and "has no data.snei settings" in capsys.readouterr().err
