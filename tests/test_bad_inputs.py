"""tests/data/bad: every broken input is one `error: FILE:RECORD: PROBLEM` line, exit 2, no
traceback and nothing written, from validate-data and from import-snei (issue 16, item 4)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from socialnav_moe import cli

ROOT = Path(__file__).resolve().parents[1]
BAD = ROOT / "tests" / "data" / "bad"
CASES = yaml.safe_load((BAD / "cases.yaml").read_text(encoding="utf-8"))
IMAGES = BAD / "images"


def one_error_line(capsys, rc: int) -> str:
    out, err = capsys.readouterr()
    assert rc == 2, (out, err)
    assert "Traceback" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: "), err
    return lines[0]


def expected_prefix(file: Path, record) -> str:
    return f"error: {file}:{record}: " if record is not None else f"error: {file}: "


def validate(capsys, file: Path, *extra) -> str:
    return one_error_line(capsys, cli.main(["validate-data", str(file), "--images", str(IMAGES),
                                            *extra]))


def import_snei(capsys, tmp_path, annotations: Path, config: Path | None = None) -> str:
    """import-snei of ``annotations``; asserts that it wrote nothing into ``tmp_path/out``."""
    out = tmp_path / "out"
    line = one_error_line(capsys, cli.main([
        "import-snei", "--config", str(config or ROOT / "config.yaml"), "--profile", "paper",
        "--annotations", str(annotations), "--images", str(IMAGES), "--out", str(out)]))
    assert not out.exists()
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".out")]   # no temporary
    return line


@pytest.mark.parametrize("case", CASES["files"], ids=lambda c: c["file"])
def test_validate_data_rejects(capsys, case):
    file = BAD / case["file"]
    line = validate(capsys, file)
    assert line.startswith(expected_prefix(file, case["record"])), line
    assert case["problem"] in line, line


@pytest.mark.parametrize("case", CASES["files"], ids=lambda c: c["file"])
def test_import_snei_rejects_and_writes_nothing(capsys, tmp_path, case):
    file = BAD / case["file"]
    line = import_snei(capsys, tmp_path, file)
    assert line.startswith(expected_prefix(file, case["record"])) and case["problem"] in line, line


def _generated(name: str) -> dict:
    rec = json.loads((BAD / "good.jsonl").read_text(encoding="utf-8").splitlines()[0])
    if name == "huge_turn":
        rec["conversations"][1]["value"] = "a" * 10_000_000
    elif name == "many_turns":
        rec["conversations"] += [{"from": "human", "value": "And then?"},
                                 {"from": "gpt", "value": "Keep going."}] * 4998
        rec["meta"]["turn_kinds"] += ["other"] * 4998
        assert len(rec["conversations"]) == 10_000
    return rec


@pytest.mark.parametrize("case", CASES["generated"], ids=lambda c: c["name"])
def test_oversized_records_are_rejected(capsys, tmp_path, case):
    file = tmp_path / f"{case['name']}.jsonl"
    file.write_text(json.dumps(_generated(case["name"])) + "\n", encoding="utf-8")
    for line in (validate(capsys, file), import_snei(capsys, tmp_path, file)):
        assert line.startswith(expected_prefix(file, case["record"])), line[:300]
        assert case["problem"] in line and len(line) < 400, line[:300]


@pytest.mark.parametrize("suffix", [".json", ".jsonl"])
def test_json_nested_too_deeply_is_one_line(capsys, tmp_path, suffix):
    """A few hundred thousand nested arrays: one error line, not a RecursionError traceback."""
    file = tmp_path / f"deep{suffix}"
    file.write_text("[" * 300_000 + "]" * 300_000 + "\n", encoding="utf-8")
    line = validate(capsys, file)
    assert line.startswith(f"error: {file}") and "nested too deeply" in line and len(line) < 300, line[:300]


def _config_with(tmp_path: Path, changes: dict) -> Path:
    cfg = yaml.safe_load((ROOT / "config.yaml").read_text(encoding="utf-8"))
    for dotted, value in changes.items():
        *path, last = dotted.split(".")
        node = cfg
        for key in path:
            node = node[int(key)] if isinstance(node, list) else node[key]
        if isinstance(value, str) and value.endswith(".txt"):
            value = str(BAD / value)          # a file of this folder
        node[last] = value
    file = tmp_path / "config.yaml"
    file.write_text(yaml.safe_dump(cfg), encoding="utf-8")
    return file


@pytest.mark.parametrize("case", CASES["configs"], ids=lambda c: c["name"])
def test_bad_config_is_one_line(capsys, tmp_path, case):
    config = _config_with(tmp_path, case["set"])
    if case.get("import"):
        line = import_snei(capsys, tmp_path, BAD / "good.jsonl", config)
        where = Path(case["set"]["profiles.paper.data.snei.test_ids"])
        assert line.startswith(expected_prefix(BAD / where, case["record"])), line
    else:
        line = validate(capsys, BAD / "good.jsonl", "--config", str(config))
        assert line.startswith(expected_prefix(config, case["record"])), line
    assert case["problem"] in line, line


def test_the_good_reference_passes(capsys):
    assert cli.main(["validate-data", str(BAD / "good.jsonl"), "--images", str(IMAGES)]) == 0
    assert capsys.readouterr().out == "ok: 2 records\n"


def test_there_are_at_least_twenty_committed_broken_inputs():
    files = [c["file"] for c in CASES["files"]]
    assert len(files) >= 20 and len(set(files)) == len(files)
    assert all((BAD / f).is_file() for f in files)
    assert (IMAGES / "escape.png").is_symlink()
