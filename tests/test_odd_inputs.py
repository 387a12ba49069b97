"""Inputs that are odd but fine are accepted, every image mode reads as the same 8-bit RGB in
every stage, and the record reader never raises anything but InputError (issue 16, item 4)."""

from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from socialnav_moe import cli, imaging
from socialnav_moe.data import records, snei
from socialnav_moe.errors import InputError

ROOT = Path(__file__).resolve().parents[1]
GOOD = ROOT / "tests" / "data" / "bad" / "good.jsonl"
GOOD_IMAGES = ROOT / "tests" / "data" / "bad" / "images"


def _validate(capsys, file: Path, images: Path = GOOD_IMAGES) -> str:
    rc = cli.main(["validate-data", str(file), "--images", str(images)])
    out, err = capsys.readouterr()
    assert rc == 0 and err == "", err
    return out


def _good_lines() -> list[str]:
    return GOOD.read_text(encoding="utf-8").splitlines()


@pytest.mark.parametrize("name,text", [
    ("bom", "\ufeff" + "\n".join(_good_lines()) + "\n"),
    ("crlf", "\r\n".join(_good_lines()) + "\r\n"),
    ("trailing_blank_lines", "\n".join(_good_lines()) + "\n\n\n  \n"),
    ("array_with_bom_and_crlf", "\ufeff[" + ",\r\n".join(_good_lines()) + "]\r\n"),
])
def test_odd_text_files_are_fine(capsys, tmp_path, name, text):
    file = tmp_path / f"{name}.jsonl"
    file.write_bytes(text.encode("utf-8"))
    assert _validate(capsys, file) == "ok: 2 records\n"
    assert [r["id"] for r in snei.load_dataset(file, GOOD_IMAGES)] == ["good-0", "good-1"]


def test_extra_unknown_keys_are_fine_and_dropped(capsys, tmp_path):
    rec = json.loads(_good_lines()[0])
    rec.update(source="elsewhere", rating=5)
    rec["conversations"][1]["confidence"] = 0.9
    file = tmp_path / "extra.jsonl"
    file.write_text(json.dumps(rec) + "\n", encoding="utf-8")
    assert _validate(capsys, file) == "ok: 1 records\n"
    out = snei.load_dataset(file, GOOD_IMAGES)[0]
    assert set(out) == {"id", "image", "conversations", "meta"}
    assert set(out["conversations"][1]) == {"from", "value"}


# Each mode, a 16 x 16 image of one value, and the RGB pixel every stage must read from it.
def _modes() -> dict[str, tuple[Image.Image, str, tuple[int, int, int]]]:
    grey16 = Image.fromarray(np.full((16, 16), 32896, dtype=np.uint16))   # 32896 / 257 = 128
    palette = Image.new("P", (16, 16), 1)
    palette.putpalette([0, 0, 0, 200, 30, 60] + [0] * 762)
    transparent_palette = palette.copy()
    transparent_palette.info["transparency"] = 1
    return {
        "grey": (Image.new("L", (16, 16), 77), "png", (77, 77, 77)),
        "palette": (palette, "png", (200, 30, 60)),
        "palette_transparent": (transparent_palette, "png", (255, 255, 255)),
        "cmyk": (Image.new("CMYK", (16, 16), (0, 0, 0, 0)), "jpeg", (255, 255, 255)),
        "grey16": (grey16, "png", (128, 128, 128)),
        "rgba_transparent": (Image.new("RGBA", (16, 16), (10, 20, 30, 0)), "png", (255, 255, 255)),
        "rgba_opaque": (Image.new("RGBA", (16, 16), (10, 20, 30, 255)), "png", (10, 20, 30)),
        "grey_alpha_half": (Image.new("LA", (16, 16), (0, 128)), "png", (127, 127, 127)),
        "rgb": (Image.new("RGB", (16, 16), (1, 2, 3)), "png", (1, 2, 3)),
    }


@pytest.mark.parametrize("mode", sorted(_modes()))
def test_every_image_mode_reads_as_the_same_rgb(capsys, tmp_path, mode):
    image, fmt, want = _modes()[mode]
    images = tmp_path / "images"
    images.mkdir()
    image.save(images / f"x.{fmt}", format=fmt.upper())
    opened_mode = Image.open(images / f"x.{fmt}").mode
    rec = json.loads(_good_lines()[0])
    rec["image"] = f"x.{fmt}"
    file = tmp_path / "one.jsonl"
    file.write_text(json.dumps(rec) + "\n", encoding="utf-8")
    assert _validate(capsys, file, images) == "ok: 1 records\n"
    for read in (imaging.open_rgb(images / f"x.{fmt}"), records.load_image(images, f"x.{fmt}")):
        arr = np.asarray(read)
        assert read.mode == "RGB" and arr.shape == (16, 16, 3) and arr.dtype == np.uint8
        # JPEG is lossy: CMYK white may come back a level or two off
        assert np.abs(arr.astype(int) - want).max() <= (2 if fmt == "jpeg" else 1), \
            (mode, opened_mode, arr[0, 0])


def test_only_imaging_opens_images():
    """Every stage reads images through imaging.open_rgb (one conversion for training,
    evaluation, augmentation, the probes, the reports): no other module calls Image.open."""
    callers = []
    for path in sorted((ROOT / "src" / "socialnav_moe").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute) \
                    and node.func.attr == "open" and getattr(node.func.value, "id", "") == "Image":
                callers.append(path.name)
    assert set(callers) == {"imaging.py"}, callers


# ----------------------------------------------------------------------------- property test
_json = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats(allow_nan=False) | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner, max_size=4),
    max_leaves=12)
_turn = st.fixed_dictionaries({"from": st.sampled_from(["human", "gpt", "user", 3]),
                               "value": st.one_of(st.text(max_size=30), st.just("<image>\nWhat should the robot do next?"), _json)})
_record = st.one_of(_json, st.fixed_dictionaries(
    {"id": st.one_of(st.text(max_size=5), st.integers(), _json),
     "image": st.sampled_from(["ok.png", "../x.png", "/abs.png", "escape.png", "bomb.png", "", 7]),
     "conversations": st.one_of(st.lists(_turn, max_size=6), _json)},
    optional={"meta": st.one_of(_json, st.fixed_dictionaries(
        {"turn_kinds": st.lists(st.sampled_from(["action", "other", 1]), max_size=4)}))}))


@settings(max_examples=150, deadline=None)
@given(st.one_of(
    st.binary(max_size=200),
    st.lists(_record, max_size=4).map(lambda rs: "".join(json.dumps(r) + "\n" for r in rs).encode()),
    st.lists(_record, max_size=4).map(lambda rs: json.dumps(rs).encode()),
))
def test_the_record_reader_raises_only_input_errors(tmp_path_factory, data):
    file = tmp_path_factory.mktemp("prop") / "x.jsonl"
    file.write_bytes(data)
    try:
        snei.load_dataset(file, GOOD_IMAGES)
    except InputError:
        pass
