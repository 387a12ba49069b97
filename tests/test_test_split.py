"""The test scenes are the report's: outside data (which writes them), evaluation and the report
(which read them as the final evaluation), no module names the test split; the training stages
and the data checks measure themselves on the validation split (``records.held_out_split``)."""

import ast
from pathlib import Path

from socialnav_moe.data.records import held_out_split

PKG = Path(__file__).resolve().parents[1] / "src" / "socialnav_moe"
READERS = ("data", "evaluate", "report")       # write the split; the final evaluation; its report
ALLOWED = {"cli.py", "arguments.py", "plan.py"}  # --split's default for evaluation; the report's file list


def names_of_the_test_split(path: Path) -> list[int]:
    """Lines where ``path`` spells the test split ("test" or a test.jsonl name) in code."""
    tree = ast.parse(path.read_text())
    docstrings = {id(n.body[0].value) for n in ast.walk(tree)
                  if isinstance(n, (ast.Module, ast.FunctionDef, ast.ClassDef)) and n.body
                  and isinstance(n.body[0], ast.Expr) and isinstance(n.body[0].value, ast.Constant)}
    return [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Constant) and id(n) not in docstrings
            and isinstance(n.value, str) and (n.value == "test" or n.value.endswith("test.jsonl"))]


def test_only_data_evaluation_and_the_report_name_the_test_split():
    found = {str(p.relative_to(PKG)): lines for p in sorted(PKG.rglob("*.py"))
             if p.relative_to(PKG).parts[0] not in READERS and p.name not in ALLOWED
             and (lines := names_of_the_test_split(p))}
    assert found == {}


def test_no_benchmark_reads_the_test_split():
    """Timing runs read the training or the validation scenes, never the report's test scenes."""
    bench = PKG.parents[1] / "benchmarks"
    found = {p.name: lines for p in sorted(bench.glob("*.py")) if (lines := names_of_the_test_split(p))}
    assert found == {}
    assert '"--split", held_out_split(data)' in (bench / "eval_bench.py").read_text()  # evaluate's default is test


def test_the_finder_finds_a_test_split(tmp_path):
    f = tmp_path / "x.py"
    f.write_text('"""Reads "test" in a docstring."""\nload_split(d, "test")\nopen(d / "val.jsonl")\n')
    assert names_of_the_test_split(f) == [2]


def test_stages_measure_themselves_on_validation_where_there_is_one(tmp_path):
    assert held_out_split(tmp_path) == "test"            # real SNEI: train/test only
    (tmp_path / "val.jsonl").write_text("")
    assert held_out_split(tmp_path) == "val"
