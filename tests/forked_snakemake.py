"""``python -m snakemake ARGS`` for the tests, without paying Snakemake's start each time.

A fresh ``python -m snakemake`` spends about 1.5 of its 2 seconds importing Snakemake and
collecting its plugins before it reads the Snakefile; the suite runs it about a hundred times.
Here one server process per test process imports Snakemake once, then runs each request in a
fork of itself: the child takes the request's working directory, environment and command line
(``sys.path[0]`` the working directory, as ``-m`` sets it), calls ``snakemake.cli.main``, runs
the exit handlers and exits with Snakemake's status. The server is started on first use and
imports nothing of the project, so each run reads the tree's own Snakefile and config.

Run as a script, this file is the server: one JSON request per line on stdin
(``{"args", "cwd", "env", "out", "err"}``), answered with ``{"pid"}`` when the child starts and
``{"returncode"}`` when it ends.
"""

from __future__ import annotations

import json
import os
import selectors
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def _child(req: dict) -> int:
    """In the fork: become Snakemake run as ``python -m snakemake ARGS`` in ``cwd``."""
    import atexit

    import snakemake.cli
    import snakemake.workflow

    os.setsid()  # its own process group: a timeout stops the jobs it started too
    os.chdir(req["cwd"])
    os.environ.clear()
    os.environ.update(req["env"])
    sys.path[0] = req["cwd"]
    snakemake.workflow.Workflow._rundir = req["cwd"]  # read off the working directory at import
    sys.argv = [str(Path(snakemake.__file__).with_name("__main__.py")), *req["args"]]
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)
    for fd, path in ((1, req["out"]), (2, req["err"])):
        os.dup2(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644), fd)
    code = 0
    try:
        snakemake.cli.main(req["args"])
    except SystemExit as e:
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    except BaseException:  # noqa: BLE001 - an uncaught error ends the run as Python would
        import traceback

        traceback.print_exc()
        code = 1
    atexit._run_exitfuncs()
    sys.stdout.flush()
    sys.stderr.flush()
    return code


def serve() -> None:
    import snakemake.cli  # noqa: F401 - the import every child inherits

    for line in sys.stdin:
        req = json.loads(line)
        pid = os.fork()
        if pid == 0:
            os._exit(_child(req))
        print(json.dumps({"pid": pid}), flush=True)
        _, status = os.waitpid(pid, 0)
        print(json.dumps({"returncode": os.waitstatus_to_exitcode(status)}), flush=True)


class _Server:
    """The client side: one server process, requests one at a time."""

    def __init__(self) -> None:
        self.proc = subprocess.Popen([sys.executable, __file__], stdin=subprocess.PIPE,
                                     stdout=subprocess.PIPE)
        self.fd = self.proc.stdout.fileno()  # read raw: a buffered reader could hold a line the selector misses
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.fd, selectors.EVENT_READ)
        self.pending = b""

    def _answer(self, deadline: float | None) -> dict | None:
        """The server's next line, or None when ``deadline`` passes first."""
        while b"\n" not in self.pending:
            wait = None if deadline is None else max(0.0, deadline - time.monotonic())
            if not self.sel.select(wait):
                return None
            chunk = os.read(self.fd, 65536)
            if not chunk:
                raise RuntimeError(f"the Snakemake server ended (status {self.proc.wait()})")
            self.pending += chunk
        line, self.pending = self.pending.split(b"\n", 1)
        return json.loads(line)

    def run(self, args: list[str], cwd: Path, env: dict, timeout: float) -> subprocess.CompletedProcess:
        with tempfile.TemporaryDirectory() as tmp:
            out, err = Path(tmp, "stdout"), Path(tmp, "stderr")
            req = {"args": list(args), "cwd": str(Path(cwd).resolve()), "env": env, "out": str(out), "err": str(err)}
            self.proc.stdin.write((json.dumps(req) + "\n").encode())
            self.proc.stdin.flush()
            pid = self._answer(None)["pid"]
            done = self._answer(time.monotonic() + timeout)
            if done is None:
                os.killpg(pid, signal.SIGKILL)
                self._answer(None)
            cmd, stdout, stderr = ["snakemake", *args], out.read_text(errors="replace"), err.read_text(errors="replace")
        if done is None:
            raise subprocess.TimeoutExpired(cmd, timeout, stdout, stderr)
        return subprocess.CompletedProcess(cmd, done["returncode"], stdout, stderr)


_SERVER: _Server | None = None


def run(*args: str, cwd: Path, env: dict, timeout: float = 900) -> subprocess.CompletedProcess:
    """``python -m snakemake ARGS`` in ``cwd`` with environment ``env``, output captured as text."""
    global _SERVER
    if _SERVER is None or _SERVER.proc.poll() is not None:
        _SERVER = _Server()
    return _SERVER.run(list(args), cwd, env, timeout)


if __name__ == "__main__":
    serve()
