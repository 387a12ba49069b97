"""The tests' Snakemake (tests/forked_snakemake.py) behaves as ``python -m snakemake``: the same
output and status, the tree's own Snakefile and environment, and a timeout that stops the
jobs it started."""

import os
import re
import subprocess
import sys
import time

import forked_snakemake
import pytest

SNAKEFILE = """
import os
rule all:
    input: "b.txt"
rule b:
    input: "a.txt"
    output: "b.txt"
    shell: "echo $GREETING > {output}"
rule slow:
    output: "slow.txt"
    shell: "echo $$ > pid.txt; sleep 60; touch {output}"
"""


@pytest.fixture
def tree(tmp_path):
    (tmp_path / "Snakefile").write_text(SNAKEFILE)
    (tmp_path / "a.txt").write_text("a\n")
    return tmp_path


def _stable(out: str) -> str:
    """Snakemake's output without what differs from run to run (dates, workflow id)."""
    return re.sub(r"^(  (Date|Workflow ID): .*|\[\w{3} \w{3} [ \d]\d [\d:]{8} \d{4}\])$", "", out, flags=re.M)


def _real(*args, cwd, env):
    return subprocess.run([sys.executable, "-m", "snakemake", *args], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=120)


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, killed but not yet reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def test_a_dry_run_prints_what_python_m_snakemake_prints(tree):
    env = dict(os.environ)
    args = ("-n", "--cores", "1")
    forked, real = forked_snakemake.run(*args, cwd=tree, env=env), _real(*args, cwd=tree, env=env)
    assert (forked.returncode, _stable(forked.stdout)) == (real.returncode, _stable(real.stdout))
    assert forked.returncode == 0 and "rule b:" in forked.stdout


def test_a_run_takes_the_requests_environment_and_a_bad_target_fails(tree):
    res = forked_snakemake.run("--cores", "1", cwd=tree, env={**os.environ, "GREETING": "hello"})
    assert res.returncode == 0, res.stderr[-2000:]
    assert (tree / "b.txt").read_text() == "hello\n"
    bad = forked_snakemake.run("--cores", "1", "nosuch.txt", cwd=tree, env=dict(os.environ))
    assert bad.returncode != 0 and "MissingRuleException" in bad.stderr + bad.stdout
    # a run that ends at once (the server's two answers may then arrive in one read) is not taken for a hang
    for _ in range(5):
        unknown = forked_snakemake.run("--no-such-option", cwd=tree, env=dict(os.environ), timeout=60)
        assert unknown.returncode == 2 and "unrecognized arguments" in unknown.stderr


def test_a_timeout_stops_snakemake_and_its_job(tree):
    with pytest.raises(subprocess.TimeoutExpired):
        forked_snakemake.run("--cores", "1", "slow.txt", cwd=tree, env=dict(os.environ), timeout=5)
    pid = int((tree / "pid.txt").read_text())
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and _alive(pid):
        time.sleep(0.1)
    assert not _alive(pid)
    # the server answers the next request
    assert forked_snakemake.run("-n", "--cores", "1", cwd=tree, env=dict(os.environ)).returncode == 0
