"""The fork server of the workflow's jobs (socialnav_moe/worker.py): a job it runs has the
exit status, output, directory and environment of the job run on its own; a job whose
environment differs runs on its own; a signal to the job reaches its child, and a job that dies
takes its child with it."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from socialnav_moe import worker

ENTRY = """
import os, sys, time
from pathlib import Path

def main(argv):
    Path("child.pid").write_text(str(os.getpid()))
    if argv[0] == "echo":
        print("out", os.getcwd(), os.environ.get("JOB_VAR"), os.environ.get("OMP_NUM_THREADS"),
              __import__("socialnav_moe.proc").proc.delegated_start())
        print("err", *argv[1:], file=sys.stderr)
        return int(argv[1])
    if argv[0] == "sleep":
        Path("started").write_text("")
        time.sleep(60)
    if argv[0] == "crash":
        raise RuntimeError("boom")
    return 0
"""


@pytest.fixture()
def running(tmp_path):
    """A worker (no preload) whose jobs run tests' ``entry.main``; yields (env, log path)."""
    (tmp_path / "entry.py").write_text(textwrap.dedent(ENTRY))
    sock = tmp_path / "w.sock"
    env = {**worker.job_environment(), "PYTHONPATH": str(tmp_path), "JOB_VAR": "x"}
    env.pop(worker.ENV, None)
    env.pop(worker.OFF, None)
    log = tmp_path / "worker.log"
    with open(log, "wb") as err:
        proc = subprocess.Popen([sys.executable, "-m", "socialnav_moe.worker", "--socket", str(sock),
                                 "--no-preload", "--entry", "entry:main", "--idle", "120"],
                                env=env, cwd=tmp_path, stderr=err)
    for _ in range(200):
        if sock.exists():
            break
        time.sleep(0.05)
    assert sock.exists(), log.read_text()
    yield {**env, worker.ENV: str(sock), "OMP_NUM_THREADS": "3"}, log
    proc.terminate()
    proc.wait(10)
    assert not sock.exists()  # the worker cleans up its socket


def job(tmp_path, env, *args, wait=True):
    cmd = [sys.executable, "-c", "import sys; from socialnav_moe.worker import delegate; "
           "code = delegate(sys.argv[1:]); sys.exit(97 if code is None else code)", *args]
    if not wait:
        return subprocess.Popen(cmd, env=env, cwd=tmp_path)
    return subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=60)


def test_a_job_runs_in_the_worker_with_its_own_status_output_directory_and_environment(tmp_path, running):
    env, log = running
    sub = tmp_path / "sub"
    sub.mkdir()
    before = time.time()
    res = job(sub, env, "echo", "3")
    assert res.returncode == 3, res.stderr
    *said, started = res.stdout.split()
    assert said == ["out", str(sub), "x", "3"]
    assert before - 1 <= float(started) <= time.time()  # the job's process start, for its timer
    assert res.stderr.strip() == "err 3"
    pid = int((sub / "child.pid").read_text())
    assert pid != os.getpid() and f"job {pid}" in log.read_text()


def test_an_exception_in_the_job_prints_its_traceback_and_fails(tmp_path, running):
    env, _ = running
    res = job(tmp_path, env, "crash")
    assert res.returncode == 1
    assert "RuntimeError: boom" in res.stderr


def test_a_job_whose_environment_differs_runs_on_its_own(tmp_path, running):
    env, log = running
    res = job(tmp_path, {**env, "HF_HUB_OFFLINE": "0"}, "echo", "0")
    assert res.returncode == 97  # delegate said: run yourself
    assert "environment differs in HF_HUB_OFFLINE" in log.read_text()


def test_without_a_worker_the_job_runs_on_its_own(tmp_path):
    env = {k: v for k, v in os.environ.items() if k != worker.ENV}
    assert job(tmp_path, env, "echo", "0").returncode == 97
    assert job(tmp_path, {**env, worker.ENV: str(tmp_path / "none.sock")}, "echo", "0").returncode == 97


def _wait_for(path: Path, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while not path.exists():
        assert time.monotonic() < end, f"{path} never appeared"
        time.sleep(0.05)


def _gone(pid: int, timeout: float = 10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        time.sleep(0.05)
    return False


def test_a_signal_to_the_job_reaches_its_child(tmp_path, running):
    env, _ = running
    proc = job(tmp_path, env, "sleep", wait=False)
    _wait_for(tmp_path / "started")
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(30) == 128 + signal.SIGTERM
    assert _gone(int((tmp_path / "child.pid").read_text()))


def test_a_job_that_dies_takes_its_child_with_it(tmp_path, running):
    env, _ = running
    proc = job(tmp_path, env, "sleep", wait=False)
    _wait_for(tmp_path / "started")
    proc.kill()
    proc.wait(30)
    assert _gone(int((tmp_path / "child.pid").read_text()))


def test_exit_codes_read_as_a_shell_reads_them():
    assert worker._exit_code(3 << 8) == 3
    assert worker._exit_code(signal.SIGKILL) == 128 + signal.SIGKILL
