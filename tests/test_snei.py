"""Conversation files: reading and validation (one `error:` line, exit 2). The SNEI import:
test_snei_import.py."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from PIL import Image, ImageFile
from snei_files import ROOT, write_image

from socialnav_moe import cli
from socialnav_moe.data import snei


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


def test_config_phrases(ds, capsys, tmp_path, monkeypatch):
    rec = record(meta=False)
    rec["conversations"][2]["value"] = "What action should the robot take?"
    f = ds([rec])
    monkeypatch.chdir(tmp_path)  # no ./config.yaml: the default phrase only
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
