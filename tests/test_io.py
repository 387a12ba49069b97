"""The one JSON / JSON Lines reader (socialnav_moe.io): records as written, and every bad file
one InputError naming the file and, where it can, the line."""

import json

import pytest

from socialnav_moe import io
from socialnav_moe.errors import InputError


def test_jsonl_round_trip_skips_blank_lines(tmp_path):
    f = tmp_path / "a.jsonl"
    recs = [{"id": "a", "n": 1}, {"id": "b", "text": "café"}]
    assert io.write_jsonl(f, recs) == 2
    f.write_text(f.read_text(encoding="utf-8").replace("\n", "\n\n  \n", 1), encoding="utf-8")
    assert io.read_jsonl(f) == recs
    assert io.read_jsonl_lines(f) == [(1, recs[0]), (4, recs[1])]  # numbers count blank lines


def test_bad_line_names_its_line_number(tmp_path):
    f = tmp_path / "a.jsonl"
    f.write_text('{"id": "a"}\n\n{"id": \n', encoding="utf-8")
    with pytest.raises(InputError) as err:
        io.read_jsonl(f)
    assert err.value.record == "line 3"
    assert str(err.value).startswith(f"{f}:line 3: malformed JSON line")


def test_pretty_printed_object_gets_a_hint(tmp_path):
    f = tmp_path / "a.jsonl"
    f.write_text(json.dumps({"id": "a"}, indent=2), encoding="utf-8")
    with pytest.raises(InputError, match="one object per line") as err:
        io.read_jsonl(f)
    assert err.value.record == "line 1"


def test_non_object_lines(tmp_path):
    f = tmp_path / "a.jsonl"
    f.write_text('{"id": "a"}\n[1, 2]\n', encoding="utf-8")
    with pytest.raises(InputError, match="must be an object, got an array") as err:
        io.read_jsonl(f)
    assert err.value.record == "line 2"
    assert io.read_jsonl(f, objects=False) == [{"id": "a"}, [1, 2]]


def test_missing_file_is_one_message(tmp_path):
    with pytest.raises(InputError) as err:
        io.read_jsonl(tmp_path / "nope.jsonl")
    assert str(err.value) == f"{tmp_path / 'nope.jsonl'}: file not found"
    with pytest.raises(InputError, match="run the stage first$"):
        io.read_json(tmp_path / "nope.json", missing="run the stage first")


def test_directory_not_utf8_and_bom(tmp_path):
    with pytest.raises(InputError, match="is a directory, expected a JSON Lines file"):
        io.read_jsonl(tmp_path)
    f = tmp_path / "a.jsonl"
    f.write_bytes(b'{"id": "a"}\n{"id": "caf\xe9"}\n')
    with pytest.raises(InputError, match=r"not UTF-8 text \(byte 0xe9\)") as err:
        io.read_jsonl(f)
    assert err.value.record == "line 2"
    f.write_bytes('\ufeff{"id": "a"}\n'.encode())
    assert io.read_jsonl(f) == [{"id": "a"}]


def test_read_json(tmp_path):
    f = tmp_path / "a.json"
    io.write_json(f, {"b": [1, 2], "a": None})
    assert io.read_json(f) == {"a": None, "b": [1, 2]}
    f.write_text('{\n  "a": 1,\n  "b": \n}\n', encoding="utf-8")
    with pytest.raises(InputError, match="malformed JSON") as err:
        io.read_json(f)
    assert err.value.record == "line 4"
