"""Action accuracy of trained models on test scenes that no run and no choice has seen.

The tiny profile's test scene ``i`` depends on ``(seed, i)`` only, so a test split of ``first + n``
scenes holds the DAG's ``first`` scenes and ``n`` new ones. This generates that split with the
project's own ``synth`` (the config copied, ``n_test`` raised), checks that its first ``first``
scenes equal the DAG's test file, keeps the new ones as the split ``fresh`` and evaluates each model
on it with the project's own ``evaluate`` (multi-turn, own answers as history, as the DAG's test):

    python benchmarks/fresh_scenes.py --models RUN/model [...] --dag-data results/tiny/data/original \
        [--n 500] [--work /tmp/fresh] [--out benchmarks/results/fresh_scenes.json]

Prints each model's action accuracy on the fresh scenes beside its ``metrics.json`` on the DAG's
test split (the folder above the model), and the means over each recipe's seeds. Writes the JSON
to ``--out``, keyed by the model folders as given (relative paths are read from the current
directory). The evaluations log to a throw-away MLflow store in ``--work``.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import statistics
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT / "src") not in sys.path:
    sys.path.insert(0, str(ROOT / "src"))

from socialnav_moe.errors import InputError  # noqa: E402
from socialnav_moe.io import read_json, read_jsonl_lines, write_json, write_jsonl  # noqa: E402
from socialnav_moe.report.inputs import METRICS  # noqa: E402

FRESH = "fresh"


def _f(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.3f}"


def _cli(*args: str, env: dict) -> None:
    subprocess.run([sys.executable, "-m", "socialnav_moe", *args], check=True, cwd=ROOT, env=env)


def raised_config(path: Path, profile: str, n_test: int, out: Path) -> Path:
    """A copy of the config whose ``profile`` generates ``n_test`` test scenes."""
    import yaml

    doc = yaml.safe_load(path.read_text())
    doc["profiles"][profile]["data"]["n_test"] = n_test
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def split_fresh(data: Path, dag_test: Path) -> int:
    """Check that ``data``'s test file starts with the DAG's test records, write the records after
    them as ``fresh.jsonl`` and return how many there are."""
    mine = [rec for _, rec in read_jsonl_lines(data / "test.jsonl")]
    dag = read_jsonl_lines(dag_test)
    for (line, rec), got in zip(dag, mine):
        if rec != got:
            raise InputError(dag_test, "differs from the regenerated test scene (scene i no longer depends "
                                       "on (seed, i) only)", record=line)
    fresh = mine[len(dag):]
    if not fresh:
        raise InputError(data / "test.jsonl", f"no scenes after the DAG's {len(dag)}")
    return write_jsonl(data / f"{FRESH}.jsonl", fresh)


def recipe_of(model: Path) -> str:
    """A model folder with its ``seedN`` part made ``seed*``: the seeds of one recipe share it."""
    return str(Path(*("seed*" if re.fullmatch(r"seed\d+", part) else part for part in model.parts)))


def means(runs: dict[str, dict]) -> dict[str, dict]:
    """Per recipe (:func:`recipe_of`), the mean fresh and DAG-test accuracy over its seeds."""
    groups: dict[str, list[dict]] = {}
    for path, r in runs.items():
        groups.setdefault(recipe_of(Path(path)), []).append(r)
    return {g: {"seeds": len(rs), **{k: statistics.fmean(v) if (v := [r[k] for r in rs if r[k] is not None])
                                     else None for k in ("fresh", "dag_test")}}
            for g, rs in groups.items()}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--models", nargs="+", type=Path, required=True, help="model folders of multi-turn recipes")
    ap.add_argument("--dag-data", type=Path, required=True, help="the DAG's dataset folder (test.jsonl)")
    ap.add_argument("--config", type=Path, default=ROOT / "config.yaml")
    ap.add_argument("--profile", default="tiny")
    ap.add_argument("--n", type=int, default=500, help="new test scenes")
    ap.add_argument("--work", type=Path, default=Path("/tmp/socialnav_fresh_scenes"))
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks/results/fresh_scenes.json")
    args = ap.parse_args(argv)
    args.work = args.work.resolve()     # the subcommands run in the repository root
    first = len(read_jsonl_lines(args.dag_data / "test.jsonl"))
    shutil.rmtree(args.work, ignore_errors=True)
    args.work.mkdir(parents=True)
    env = {**os.environ, "MLFLOW_TRACKING_URI": f"sqlite:///{args.work / 'mlflow.db'}",
           "PYTHONPATH": str(ROOT / "src")}
    cfg = raised_config(args.config, args.profile, first + args.n, args.work / "config.yaml")
    data = args.work / "data"
    _cli("synth", "--config", str(cfg), "--profile", args.profile, "--out", str(data), env=env)
    n = split_fresh(data, args.dag_data / "test.jsonl")
    runs = {}
    for i, model in enumerate(args.models):
        out = args.work / f"eval{i}"
        _cli("evaluate", "--config", str(cfg), "--profile", args.profile, "--model", str(model.resolve()),
             "--data", str(data), "--split", FRESH, "--turns", "multi", "--fps-frames", "0",
             "--out", str(out), env=env)
        got = read_json(out / METRICS)
        dag = model.parent / METRICS if (model.parent / METRICS).is_file() else None
        runs[str(model)] = {"fresh": got["action_accuracy"], "n": got["n"],
                            "dag_test": read_json(dag)["action_accuracy"] if dag else None}
    mean = means(runs)
    result = {"profile": args.profile, "dag_test_scenes": first, "fresh_scenes": n, "runs": runs, "mean": mean}
    for path, r in runs.items():
        print(f"{path}: fresh {r['fresh']:.3f} (n={r['n']}), DAG test {_f(r['dag_test'])}")
    for group, m in mean.items():
        print(f"{group}, mean over {m['seeds']} seed(s): fresh {_f(m['fresh'])}, DAG test {_f(m['dag_test'])}")
    write_json(args.out, result)
    return result


if __name__ == "__main__":
    main()
