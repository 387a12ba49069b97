"""Conversation files: reading, validation (one `error:` line, exit 2) and the SNEI import."""

from __future__ import annotations

import copy
import json
import shutil
from pathlib import Path

import pytest
import yaml
from PIL import Image, ImageFile

from socialnav_moe import cli
from socialnav_moe.data import snei

ROOT = Path(__file__).resolve().parents[1]
FIXTURE = Path(__file__).resolve().parent / "fixtures" / "snei_llava.json"


def write_image(path: Path, fmt: str = "PNG", size=(16, 16), color=(90, 120, 30)) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.new("RGB", size, color).save(path, format=fmt)
    return path


def record(rid="r-0", image="a.png", meta=True, **kw) -> dict:
    rec = {"id": rid, "image": image, "conversations": [
        {"from": "human", "value": "<image>\nHow many people are there?"},
        {"from": "gpt", "value": "Two people, both on the left."},
        {"from": "human", "value": "What should the robot do next?"},
        {"from": "gpt", "value": "Slow down and keep right."},
    ]}
    if meta:
        rec["meta"] = {"turn_kinds": ["other", "action"], "action": "slow_right"}
    rec.update(kw)
    return rec


@pytest.fixture
def ds(tmp_path):
    """A folder with images a.png, b.png and a writer for a JSON Lines file."""
    images = tmp_path / "images"
    write_image(images / "a.png")
    write_image(images / "b.png", color=(10, 10, 200))

    def write(records, name="train.jsonl", array=False) -> Path:
        f = tmp_path / name
        if array:
            f.write_text(json.dumps(records, indent=1), encoding="utf-8")
        else:
            f.write_text("".join(json.dumps(r) + "\n" for r in records), encoding="utf-8")
        return f

    write.images = images
    write.root = tmp_path
    return write


def validate(capsys, file, images, *extra) -> tuple[int, str, str]:
    rc = cli.main(["validate-data", str(file), "--images", str(images), *extra])
    out, err = capsys.readouterr()
    return rc, out, err


def assert_error(capsys, file, images, *fragments, extra=()) -> str:
    rc, out, err = validate(capsys, file, images, *extra)
    assert rc == 2, (out, err)
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    assert "Traceback" not in err and out == ""
    for frag in fragments:
        assert frag in lines[0], lines[0]
    return lines[0]


# ----------------------------------------------------------------------------- good files
def test_jsonl_ok(ds, capsys):
    f = ds([record("r-0"), record("r-1", image="b.png")])
    rc, out, err = validate(capsys, f, ds.images)
    assert (rc, out, err) == (0, "ok: 2 records\n", "")


def test_json_array_ok(ds, capsys):
    f = ds([record("r-0"), record("r-1", image="b.png"), record("r-2")], name="x.json",
           array=True)
    assert validate(capsys, f, ds.images)[:2] == (0, "ok: 3 records\n")


def test_raw_llava_without_meta_gets_turn_kinds(ds):
    f = ds([record("r-0", meta=False)], array=True)
    (rec,) = snei.load_dataset(f, ds.images)
    assert rec["meta"]["turn_kinds"] == ["other", "action"]
    assert snei.action_pair_index(rec) == 1
    assert snei.action_turn(rec) == ("What should the robot do next?", "Slow down and keep right.")
    assert snei.pairs(rec)[0][0].startswith("<image>")


def test_first_matching_question_is_the_action_turn(ds):
    rec = record(meta=False)
    rec["conversations"][0]["value"] = "<image>\nWhat should the robot do?"
    (out,) = snei.load_dataset(ds([rec]), ds.images)
    assert out["meta"]["turn_kinds"] == ["action", "other"]


def test_normalised_records_keep_meta_and_drop_extra_keys(ds):
    rec = record(rid=7, extra="x")
    (out,) = snei.load_dataset(ds([rec]), ds.images)
    assert out["id"] == "7" and "extra" not in out
    assert out["meta"] == {"turn_kinds": ["other", "action"], "action": "slow_right"}
    assert set(out) == {"id", "image", "conversations", "meta"}


def test_config_phrases(ds, capsys):
    rec = record(meta=False)
    rec["conversations"][2]["value"] = "What action should the robot take?"
    f = ds([rec])
    assert_error(capsys, f, ds.images, "no action turn")
    rc, out, _ = validate(capsys, f, ds.images, "--config", str(ROOT / "config.yaml"))
    assert (rc, out) == (0, "ok: 1 records\n")


# ----------------------------------------------------------------------------- bad records
def _drop(key):
    def f(r):
        del r[key]
    return f


def _drop_turn_key(key):
    def f(r):
        del r["conversations"][1][key]
    return f


def _set(key, value):
    def f(r):
        r[key] = value
    return f


def _turn(t, **kw):
    def f(r):
        r["conversations"][t].update(kw)
    return f


BAD = {
    "missing id": (_drop("id"), "record 2", "missing field 'id'"),
    "missing image": (_drop("image"), "r-0", "missing field 'image'"),
    "missing conversations": (_drop("conversations"), "r-0", "missing field 'conversations'"),
    "missing from": (_drop_turn_key("from"), "r-0", "turn 2: missing field 'from'"),
    "missing value": (_drop_turn_key("value"), "r-0", "turn 2: missing field 'value'"),
    "id type": (_set("id", ["x"]), "record 2", "field 'id' must be a string"),
    "image type": (_set("image", 3), "r-0", "field 'image' must be a string"),
    "conversations type": (_set("conversations", {"from": "human"}), "r-0",
                           "field 'conversations' must be an array"),
    "value type": (_turn(1, value=5), "r-0", "turn 2: field 'value' must be a string"),
    "turn type": (lambda r: r["conversations"].__setitem__(1, "hi"), "r-0",
                  "turn 2 must be an object"),
    "meta type": (_set("meta", [1]), "r-0", "field 'meta' must be an object"),
    "empty conversation": (_set("conversations", []), "r-0", "empty conversation"),
    "unknown speaker": (_turn(1, **{"from": "assistant"}), "r-0", "unknown speaker 'assistant'"),
    "not alternating": (_turn(3, **{"from": "human"}), "r-0",
                        "turn 4 is from 'human', expected 'gpt'"),
    "starts with gpt": (lambda r: r["conversations"].pop(0), "r-0",
                        "turn 1 is from 'gpt', expected 'human'"),
    "ends with human": (lambda r: r["conversations"].pop(), "r-0",
                        "ends with a 'human' turn"),
    "no image token": (_turn(0, value="How many people?"), "r-0", "no '<image>' token"),
    "second image token": (_turn(2, value="<image> What should the robot do next?"), "r-0",
                           "turn 3 holds '<image>'"),
    "empty value": (_turn(1, value="  "), "r-0", "turn 2 has an empty value"),
    "turn_kinds length": (lambda r: r["meta"].update(turn_kinds=["action"]), "r-0",
                          "1 entries for 2 human/gpt pairs"),
    "two actions": (lambda r: r["meta"].update(turn_kinds=["action", "action"]), "r-0",
                    "2 'action' entries, expected exactly one"),
    "no action kind": (lambda r: r["meta"].update(turn_kinds=["other", "other"]), "r-0",
                       "0 'action' entries"),
    "turn_kinds type": (lambda r: r["meta"].update(turn_kinds="action"), "r-0",
                        "meta.turn_kinds must be an array of strings"),
    "missing image file": (_set("image", "nope.png"), "r-0", "image file not found"),
    "absolute image path": (lambda r: r.update(image=str(Path("/tmp/a.png").absolute())), "r-0",
                            "is absolute"),
    "dotdot image path": (_set("image", "../images/a.png"), "r-0", "escapes the image folder"),
    "dotdot inside": (_set("image", "sub/../../x.png"), "r-0", "escapes the image folder"),
    "image is a dir": (_set("image", "."), "r-0", "is not a file"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_record(ds, capsys, case):
    mutate, where, problem = BAD[case]
    bad = record("r-0")
    mutate(bad)
    f = ds([record("ok-0", image="b.png"), bad])
    line = assert_error(capsys, f, ds.images, problem)
    assert line.startswith(f"error: {f}:{where}: "), line


def test_no_matching_question_raw(ds, capsys):
    rec = record(meta=False)
    rec["conversations"][2]["value"] = "Anything else?"
    assert_error(capsys, ds([rec], array=True), ds.images, ":r-0: no action turn")


def test_duplicate_id(ds, capsys):
    f = ds([record("r-0"), record("r-1"), record("r-0", image="b.png")])
    assert_error(capsys, f, ds.images, f"{f}:r-0: duplicate id (also record 1)")


def test_record_not_object_in_array(ds, capsys):
    f = ds([record("r-0"), "text"], array=True)
    assert_error(capsys, f, ds.images, f"{f}:record 2: record must be an object")


def test_empty_file(ds, capsys):
    f = ds.root / "empty.jsonl"
    f.write_text("\n\n", encoding="utf-8")
    assert_error(capsys, f, ds.images, "no records")


# ----------------------------------------------------------------------------- bad files
def test_not_utf8(ds, capsys):
    f = ds([record("r-0"), record("r-1")])
    f.write_bytes(f.read_bytes() + b'{"id": "caf\xe9"}\n')
    assert_error(capsys, f, ds.images, f"{f}:line 3: not UTF-8")


def test_malformed_json_line(ds, capsys):
    f = ds([record("r-0")])
    f.write_text(f.read_text() + '{"id": "r-1", \n', encoding="utf-8")
    assert_error(capsys, f, ds.images, f"{f}:line 2: malformed JSON line")


def test_malformed_json_array(ds, capsys):
    f = ds.root / "bad.json"
    f.write_text('[\n {"id": "a"},\n {"id": }\n]', encoding="utf-8")
    assert_error(capsys, f, ds.images, f"{f}:line 3: malformed JSON")


def test_pretty_printed_single_object(ds, capsys):
    f = ds.root / "obj.json"
    f.write_text(json.dumps(record(), indent=2), encoding="utf-8")
    assert_error(capsys, f, ds.images, ":line 1: malformed JSON line", "array of records")


@pytest.mark.parametrize("line", ["42", '"text"', "[1]", "null", "[1]\n[2]"])
def test_top_level_not_record(ds, capsys, line):
    f = ds.root / "x.jsonl"
    f.write_text(line + "\n", encoding="utf-8")
    err = assert_error(capsys, f, ds.images)
    assert ":line 1:" in err or ":record 1:" in err or ":line 2: malformed JSON" in err


def test_file_is_directory(ds, capsys):
    assert_error(capsys, ds.root, ds.images, "is a directory")


def test_file_missing(ds, capsys):
    assert_error(capsys, ds.root / "nope.jsonl", ds.images, "nope.jsonl: file not found")


def test_images_dir_missing(ds, capsys):
    f = ds([record()])
    assert_error(capsys, f, ds.root / "nowhere", "image folder not found")


# ----------------------------------------------------------------------------- bad images
def test_garbage_image(ds, capsys):
    (ds.images / "g.png").write_bytes(b"not an image at all")
    assert_error(capsys, ds([record(image="g.png")]), ds.images, "unreadable image")


@pytest.mark.parametrize("fmt,name", [("PNG", "t.png"), ("JPEG", "t.jpg")])
@pytest.mark.parametrize("lenient", [False, True])
def test_truncated_image(ds, capsys, monkeypatch, fmt, name, lenient):
    import numpy as np

    path = ds.images / name
    noise = np.random.default_rng(0).integers(0, 256, (48, 48, 3), dtype=np.uint8)
    Image.fromarray(noise).save(path, format=fmt)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    if lenient:  # someone else set Pillow lenient: validation must still fail
        monkeypatch.setattr(ImageFile, "LOAD_TRUNCATED_IMAGES", True)
    assert_error(capsys, ds([record(image=name)]), ds.images, "r-0: unreadable image")
    assert ImageFile.LOAD_TRUNCATED_IMAGES is lenient  # restored


def test_symlink_outside(ds, capsys, tmp_path):
    outside = write_image(tmp_path / "elsewhere" / "o.png")
    (ds.images / "link.png").symlink_to(outside)
    assert_error(capsys, ds([record(image="link.png")]), ds.images, "resolves outside")


def test_symlink_inside_is_fine(ds, capsys):
    (ds.images / "sub").mkdir()
    (ds.images / "sub" / "l.png").symlink_to(ds.images / "a.png")
    assert validate(capsys, ds([record(image="sub/l.png")]), ds.images)[0] == 0


def test_read_records_formats(ds):
    recs = [record("r-0"), record("r-1")]
    assert snei.read_records(ds(recs, name="a.json", array=True)) == recs
    f = ds(recs, name="b.jsonl")
    f.write_text("\n" + f.read_text() + "\n\n", encoding="utf-8")
    assert snei.read_records(f) == recs


# ----------------------------------------------------------------------------- import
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
