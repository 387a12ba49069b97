"""Every command the project documents runs as written (issue 31, item 1).

The commands are read from the README's ``bash`` blocks and inline ``snakemake`` spans, and from
the usage lines in the headers of the Snakefile and the profiles. Each one runs, word for word,
in a copy of the workflow whose paper profile reads a stand-in SNEI folder. Where it would
train, it runs as a dry run: Snakemake with ``-n``, ``make`` with ``-n`` (and the Snakemake
command it prints, dry), a stage whose arguments name a model or file that only a run makes
(placeholders such as ``FILE``, ``...``, ``[--json]``) through the CLI's own argument parser. A
command of a kind this file does not know fails the test, so a new kind of documented command
must come with a way to check it.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import pytest
from snei_files import paper_tree

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
FENCE = re.compile(r"^```bash\n(.*?)^```", re.S | re.M)
INLINE = re.compile(r"`(snakemake [^`]+)`")  # inline python spans name a subcommand, not a command
HEADER = re.compile(r"^#\s+((?:snakemake|python -m socialnav_moe) .*?)(?:\s+#.*)?$", re.M)
# Stages that train nothing and need no model: run for real, not parsed only.
LIGHT = {"--help", "sizes", "import-snei"}
# Commands that cannot run inside a test as written, each with the test that covers it instead.
NOT_RUN = {
    "curl": "needs a served trained model; tests/test_navigator.py posts the same request",
}


def _strip_comment(line: str) -> str:
    """``line`` without a trailing shell comment (a ``#`` outside quotes, after a blank)."""
    quote, out = None, []
    for i, ch in enumerate(line):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch == "#" and (i == 0 or line[i - 1].isspace()):
            return "".join(out).rstrip()
        out.append(ch)
    return line.rstrip()


def _block_commands(block: str) -> list[str]:
    """The commands of one ``bash`` block: continuation lines joined, comments and blanks dropped."""
    text = re.sub(r"\\\n\s*", " ", block)
    return [c for c in (_strip_comment(line) for line in text.splitlines()) if c.strip()]


def documented_commands() -> list[tuple[str, str]]:
    """``(where, command)`` for every documented command, in reading order, without repeats."""
    found: list[tuple[str, str]] = []
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    for block in FENCE.findall(readme):
        found += [("README.md", c) for c in _block_commands(block)]
    found += [("README.md", c.strip()) for c in INLINE.findall(readme)]
    for doc in sorted((ROOT / "profiles").glob("*/README.md")):
        found += [(str(doc.relative_to(ROOT)), c.strip()) for c in INLINE.findall(doc.read_text(encoding="utf-8"))]
    for name in ["Snakefile", *sorted(str(p.relative_to(ROOT)) for p in (ROOT / "profiles").glob("*/config.yaml"))]:
        found += [(name, c.strip()) for c in HEADER.findall((ROOT / name).read_text(encoding="utf-8"))]
    seen, unique = set(), []
    for where, cmd in found:
        if cmd not in seen:
            seen.add(cmd)
            unique.append((where, cmd))
    return unique


COMMANDS = documented_commands()


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """A copy of the workflow, its paper profile on a stand-in SNEI folder."""
    root = tmp_path_factory.mktemp("documented")
    paper_tree(root)
    return root


def _env():
    env = {k: v for k, v in os.environ.items() if k != "MLFLOW_TRACKING_URI"}
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"  # snakemake, python, mlflow of this env
    return env


def _sh(cmd: str, cwd: Path, timeout: int = 600) -> subprocess.CompletedProcess:
    return subprocess.run(["bash", "-c", cmd], cwd=cwd, capture_output=True, text=True,
                          timeout=timeout, env=_env())


def _dry(cmd: str) -> str:
    """A Snakemake command as a dry run (``-n`` after ``snakemake`` unless it has one)."""
    words = cmd.split()
    return cmd if "-n" in words or "--dry-run" in words else cmd.replace("snakemake ", "snakemake -n ", 1)


def _has_placeholder(words: list[str]) -> bool:
    """Whether the words hold something a reader fills in: an upper-case name, ``...``, ``[opt]``."""
    return any(re.fullmatch(r"[A-Z][A-Z_.]*", w) or "..." in w or w.startswith("[") for w in words)


def _parse_only(words: list[str]) -> None:
    """The CLI's argument parser takes the words (optional ``[...]`` groups included)."""
    from socialnav_moe import cli

    argv = [w.strip("[]") for w in words]
    cli.build_parser().parse_args(argv)  # SystemExit on an unknown subcommand or argument


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _serve_briefly(cmd: str, cwd: Path) -> None:
    """Start a server command (on a free port), wait for its page to answer, stop it."""
    port = _free_port()
    proc = subprocess.Popen(["bash", "-c", f"exec {cmd} --port {port}"], cwd=cwd, env=_env(),
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            assert proc.poll() is None, proc.stderr.read()[-2000:]
            try:
                with urllib.request.urlopen(f"http://127.0.0.1:{port}/", timeout=5) as r:
                    assert r.status == 200
                    return
            except OSError:
                time.sleep(1)
        raise AssertionError(f"{cmd}: no answer on port {port} in 120 s")
    finally:
        proc.terminate()
        proc.wait(timeout=30)


def test_the_documentation_has_commands_of_every_kind():
    """The reader picks up the commands it should: a changed README layout cannot silently
    leave this file with nothing to run."""
    cmds = [c for _, c in COMMANDS]
    assert "make test" in cmds and "make reports" in cmds
    assert any(c.startswith("snakemake") and "--config profile=smoke" in c for c in cmds)
    assert any("profiles/slurm" in c for c in cmds) and any(c.startswith("python -m socialnav_moe") for c in cmds)
    for name in ("Snakefile", "profiles/slurm/config.yaml"):
        assert HEADER.findall((ROOT / name).read_text(encoding="utf-8")), name


def test_the_old_config_form_is_what_fails(tree):
    """The check can fail: targets after ``--config`` without ``--`` are taken as config."""
    res = _sh("snakemake -n --cores 2 --config profile=smoke reports/all", tree)
    assert res.returncode != 0 and "Invalid config definition" in res.stderr + res.stdout


@pytest.mark.parametrize("where, cmd", COMMANDS, ids=[c[:70] for _, c in COMMANDS])
def test_documented_command_runs_as_written(where, cmd, tree):
    words = shlex.split(cmd)
    if words[0] in NOT_RUN:
        pytest.skip(NOT_RUN[words[0]])
    if "conda" in words and shutil.which("conda") is None:
        pytest.skip("Snakemake's conda deployment needs conda, which this machine has not; "
                    "tests/test_environment.py checks envs/socialnav.yaml against the lock file")
    if words[0] == "make":
        res = _sh(f"make -n {' '.join(words[1:])}", ROOT)  # -n: prints, runs nothing
        assert res.returncode == 0, res.stderr[-2000:]
        for line in res.stdout.splitlines():  # what make would run, dry
            if " -m pytest" in line or "ruff check" in line:
                continue
            if "snakemake " in line:
                sm = _sh(_dry(line.strip().replace(".venv/bin/snakemake", "snakemake")), tree)
                assert sm.returncode == 0, f"{where}: {cmd} -> {line}\n{sm.stderr[-3000:]}"
        return
    if words[0] == "snakemake":
        res = _sh(_dry(cmd), tree)
        assert res.returncode == 0, f"{where}: {cmd}\n{res.stderr[-3000:]}"
        return
    if words[:3] == ["python", "-m", "socialnav_moe"]:
        if words[3] in LIGHT and not _has_placeholder(words):
            res = _sh(cmd, tree)
            assert res.returncode == 0, f"{where}: {cmd}\n{res.stderr[-3000:]}"
        else:
            _parse_only(words[3:])
        return
    if words[:2] == ["mlflow", "ui"]:
        _serve_briefly(cmd, tree)
        return
    raise AssertionError(f"{where}: no check for documented command {cmd!r}: add one here")
