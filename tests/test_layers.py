"""The package's floors import one way: ground -> data -> scoring -> model -> train -> evaluate
-> checks -> analysis -> report -> cli (docs/architecture.md), with no import circle, counting imports inside
functions too; no source file is much over 400 lines; ``benchmarks/`` holds timing benches that use the
package's public names only."""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "socialnav_moe"
GROUND = {"errors", "io", "arguments", "imaging", "proc", "config", "settings", "training_settings", "context", "tracking", "plan",
          "checkout", "shipped"}
FLOORS = ["ground", "data", "scoring", "model", "train", "evaluate", "checks", "analysis", "report", "cli"]
BENCHMARKS = PKG.parents[1] / "benchmarks"


def module_name(path: Path) -> str:
    parts = path.relative_to(PKG.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def floor(module: str) -> str:
    top = module.split(".")[1] if "." in module else ""
    if top in GROUND or top == "":
        return "ground"
    if top in ("cli", "__main__", "worker"):
        return "cli"
    return top


def imports(path: Path) -> set[str]:
    """The package modules ``path`` imports (a module, or the module a name comes from)."""
    mod = module_name(path)
    package = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parent = package.split(".")[:len(package.split(".")) - node.level + 1]
                base = ".".join(parent + ([base] if base else []))
            if not base.startswith("socialnav_moe"):
                continue
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                is_module = (PKG.parent / (sub.replace(".", "/") + ".py")).exists() or \
                    (PKG.parent / sub.replace(".", "/")).is_dir()
                out.add(sub if is_module else base)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names if a.name.startswith("socialnav_moe")}
    return out - {mod}


def graph() -> dict[str, set[str]]:
    return {module_name(p): imports(p) for p in sorted(PKG.rglob("*.py"))}


def upward_imports(g: dict[str, set[str]]) -> list[str]:
    """Each import of a module from a floor above its own."""
    return [f"{m} ({floor(m)}) imports {d} ({floor(d)})" for m, deps in sorted(g.items()) for d in sorted(deps)
            if FLOORS.index(floor(d)) > FLOORS.index(floor(m))]


def test_no_import_goes_up_a_floor():
    assert upward_imports(graph()) == []


def test_the_workflow_imports_no_report_module():
    """The rules build their targets from ``plan`` (the DAG's recipes, seeds and files), the
    floor the report reads them from too; no rule file imports the report."""
    import re

    root = PKG.parents[1]
    texts = [(root / "Snakefile").read_text()] + [p.read_text() for p in sorted((root / "workflow").rglob("*.smk"))]
    lines = [line.strip() for t in texts for line in t.splitlines()
             if re.match(r"\s*(from|import)\s+socialnav_moe", line)]
    assert any("socialnav_moe import plan" in line for line in lines)
    assert [line for line in lines if re.search(r"socialnav_moe\.report\b|socialnav_moe import .*\breport\b", line)] == []


def test_the_floor_check_finds_an_upward_import():
    g = {"socialnav_moe.io": {"socialnav_moe.report.assemble"}, "socialnav_moe.report.assemble": {"socialnav_moe.io"},
         "socialnav_moe.data.synth": {"socialnav_moe.model.build"}}
    assert upward_imports(g) == ["socialnav_moe.data.synth (data) imports socialnav_moe.model.build (model)",
                                 "socialnav_moe.io (ground) imports socialnav_moe.report.assemble (report)"]


def cycles(g: dict[str, set[str]]) -> list[list[str]]:
    """Every strongly connected component of more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in g.get(v, ()):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in g:
        if v not in index:
            visit(v)
    return out


def test_no_import_circle():
    assert cycles(graph()) == []


def test_the_circle_finder_finds_a_circle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


@pytest.mark.parametrize("path", sorted(PKG.rglob("*.py")), ids=lambda p: str(p.relative_to(PKG)))
def test_no_source_file_much_over_400_lines(path):
    assert len(path.read_text().splitlines()) <= 420


def private_uses(path: Path) -> list[str]:
    """Each private name (``_x``) of the package that ``path`` imports or reads off a package module."""
    tree = ast.parse(path.read_text())
    modules = set()
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("socialnav_moe"):
            for a in node.names:
                (out.append(f"{node.module}.{a.name}") if a.name.startswith("_") else modules.add(a.asname or a.name))
        elif isinstance(node, ast.Import):
            modules |= {a.asname or a.name.split(".")[0] for a in node.names if a.name.startswith("socialnav_moe")}
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr.startswith("_") and not node.attr.startswith("__") \
                and isinstance(node.value, ast.Name) and node.value.id in modules:
            out.append(f"{node.value.id}.{node.attr}")
    return out


@pytest.mark.parametrize("path", sorted(BENCHMARKS.glob("*.py")), ids=lambda p: p.name)
def test_benchmarks_are_timing_benches_on_public_names(path):
    text = path.read_text()
    assert path.name.endswith("_bench.py"), "benchmarks/ holds timing benches (*_bench.py) only"
    assert "sys.path" not in text
    assert private_uses(path) == []


def test_the_private_name_finder_finds_one(tmp_path):
    f = tmp_path / "x_bench.py"
    f.write_text("from socialnav_moe.data import planner\nfrom socialnav_moe.io import _umask\n"
                 "planner._lateral_reach()\nplanner.trace(None)\n")
    assert private_uses(f) == ["socialnav_moe.io._umask", "planner._lateral_reach"]
