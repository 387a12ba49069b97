"""A fork server for the workflow's jobs: torch, transformers and trl imported once, not per job.

A job of the tiny or smoke DAG spends about 7 s importing torch, transformers, trl, mlflow and
datasets before its stage starts; on the smoke profile's 88 jobs that is most of the run. When
Snakemake runs the jobs on this machine, the Snakefile's ``onstart`` starts one worker
(``python -m socialnav_moe.worker --socket PATH``), which imports those libraries and waits on a
UNIX socket; ``SOCIALNAV_WORKER=PATH`` tells the jobs where it is.

A job's ``python -m socialnav_moe ARGS`` then :func:`delegate`\\ s: it sends its arguments,
working directory and environment, with its standard input, output and error, and the worker
forks a child that runs ``socialnav_moe.cli.main(ARGS)`` there, as the job's process would (the
child imports the package's own modules itself, so it runs the code on disk). The job waits
for the child's exit status and exits with it; a signal it receives (Snakemake's cancel, a
user's kill) goes on to the child, and a job that dies takes its child with it.

The child starts as a fresh process would: the random generators are seeded as at start-up
(torch's default seed, Python's and NumPy's from the OS), signal handlers are the defaults,
and it ends through the interpreter's normal exit. The worker runs nothing but imports, so no
thread pool exists when it forks.

The job runs on its own, exactly as without a worker, when anything does not fit:
``SOCIALNAV_WORKER`` unset or the socket gone (a cluster node, a job started by hand), a
distributed launch (``RANK`` set), or an interpreter, ``sys.path`` or environment (all but
``OMP_NUM_THREADS``) that differs from the worker's: libraries read some variables when they
are imported. ``SOCIALNAV_NO_WORKER=1`` turns the worker off for a run.
"""

from __future__ import annotations

import argparse
import json
import os
import selectors
import signal
import socket
import sys
import time
from dataclasses import dataclass

from socialnav_moe.proc import mark_delegated_start, process_start

ENV = "SOCIALNAV_WORKER"
OFF = "SOCIALNAV_NO_WORKER"
# per job and read at run time only (threads: proc.set_threads), or set by the job's shell
VARYING = ("OMP_NUM_THREADS", ENV, "SHLVL", "_", "PWD", "OLDPWD")
PRELOAD = ("torch", "numpy", "PIL.Image", "safetensors.torch", "transformers", "peft",
           "accelerate", "datasets", "trl", "mlflow", "mlflow.store.tracking.sqlalchemy_store",
           "sqlalchemy", "sentence_transformers", "bert_score", "albumentations",
           "transformers.models.llava.modeling_llava", "transformers.models.siglip.modeling_siglip",
           "transformers.models.clip.modeling_clip", "transformers.models.phi.modeling_phi",
           "transformers.models.qwen2.modeling_qwen2",
           "transformers.models.stablelm.modeling_stablelm", "transformers.trainer")
POLL_S = 0.05


def fingerprint(env: dict | None = None) -> dict:
    """What a job and the worker must share: interpreter, import path, environment."""
    env = dict(os.environ if env is None else env)
    return {"executable": sys.executable, "path": list(sys.path[1:]),  # [0]: the job's own
            "env": {k: v for k, v in sorted(env.items()) if k not in VARYING}}


# ----------------------------------------------------------------------------- messages
def _send(conn: socket.socket, msg: dict, fds: list[int] | None = None) -> None:
    data = json.dumps(msg).encode()
    frame = len(data).to_bytes(8, "big") + data
    if fds:
        socket.send_fds(conn, [frame], fds)
    else:
        conn.sendall(frame)


def _recv(conn: socket.socket, with_fds: bool = False) -> tuple[dict | None, list[int]]:
    """One message (None at end of stream) and the descriptors that came with it."""
    fds: list[int] = []
    if with_fds:
        head, fds, _, _ = socket.recv_fds(conn, 8, 3)
    else:
        head = conn.recv(8)
    while head and len(head) < 8:
        more = conn.recv(8 - len(head))
        if not more:
            return None, fds
        head += more
    if not head:
        return None, fds
    size, data = int.from_bytes(head, "big"), b""
    while len(data) < size:
        more = conn.recv(size - len(data))
        if not more:
            return None, fds
        data += more
    return json.loads(data), fds


# ----------------------------------------------------------------------------- the job's side
def delegate(argv: list[str]) -> int | None:
    """Run ``argv`` in the worker; its exit status, or None where the job must run itself."""
    path = os.environ.get(ENV)
    if not path or os.environ.get(OFF) or "RANK" in os.environ or not os.path.exists(path):
        return None
    conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    try:
        conn.connect(path)
        _send(conn, {"argv": [sys.argv[0], *argv], "cwd": os.getcwd(), "path0": sys.path[0],
                     "started": process_start(), "env": dict(os.environ),
                     "fingerprint": fingerprint()}, fds=[0, 1, 2])
        reply, _ = _recv(conn)
    except OSError:
        conn.close()
        return None
    if not reply or "pid" not in reply:
        conn.close()
        return None
    pid = reply["pid"]

    def forward(signum, _frame):
        try:
            os.kill(pid, signum)
        except ProcessLookupError:
            pass

    for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, forward)
    try:
        while True:
            try:
                done, _ = _recv(conn)
                break
            except InterruptedError:  # pragma: no cover - PEP 475 retries recv itself
                continue
    finally:
        conn.close()
    if not done or "exit" not in done:
        print(f"error: the worker lost job {pid} ({path})", file=sys.stderr)
        return 1
    return int(done["exit"])


# ----------------------------------------------------------------------------- the worker's side
@dataclass
class Request:
    """A job the worker forked for: what the child runs."""

    argv: list[str]
    cwd: str
    path0: str  # the job's sys.path[0]: its script's folder, or its directory with -m
    started: float  # when the job's own process started (its stage timer counts from there)
    env: dict


def _exit_code(status: int) -> int:
    code = os.waitstatus_to_exitcode(status)
    return 128 - code if code < 0 else code  # killed by signal N: 128 + N, as a shell says


def _become_job(req: Request, fds: list[int]) -> None:
    """In the forked child: the job's descriptors, directory, environment and a fresh start."""
    import random

    for target, fd in enumerate(fds):  # the worker's own 0-2 stay open, so fd > 2
        if fd != target:
            os.dup2(fd, target)
            os.close(fd)
    os.chdir(req.cwd)
    os.environ.clear()
    os.environ.update(req.env)
    sys.argv = list(req.argv)
    sys.path[0] = req.path0
    mark_delegated_start(req.started)
    for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGCHLD):
        signal.signal(sig, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    tty = os.isatty(1)
    sys.stdout = sys.__stdout__ = open(1, "w", buffering=1 if tty else -1, closefd=False)
    sys.stderr = sys.__stderr__ = open(2, "w", buffering=1, closefd=False, errors="backslashreplace")
    sys.stdin = sys.__stdin__ = open(0, closefd=False)
    random.seed()
    if "numpy" in sys.modules:
        sys.modules["numpy"].random.seed()
    if "torch" in sys.modules:
        torch = sys.modules["torch"]
        torch.manual_seed(torch.initial_seed())  # the generator's state at start-up


def _mismatch(mine: dict, msg: dict | None, fds: list[int]) -> str | None:
    """Why a job cannot run in this worker (None: it can)."""
    if not msg or len(fds) != 3:
        return "a malformed request"
    theirs = msg.get("fingerprint") or {}
    for key in ("executable", "path"):
        if theirs.get(key) != mine[key]:
            return f"another {key}"
    env = theirs.get("env") or {}
    keys = sorted(k for k in {*env, *mine["env"]} if env.get(k) != mine["env"].get(k))
    if os.environ.get("SOCIALNAV_WORKER_DEBUG"):
        return "; ".join(f"{k}: {env.get(k)!r} vs {mine['env'].get(k)!r}" for k in keys) or None
    return f"environment differs in {', '.join(keys)}" if keys else None


def serve(path: str, mine: dict, parent: int | None = None, idle_s: float = 3600.0) -> Request | None:
    """Accept jobs on ``path`` until ``parent`` is gone or ``idle_s`` pass without a job; a job
    runs here where its :func:`fingerprint` is ``mine`` (the worker's, before its imports).

    Returns None in the worker when it stops, and the :class:`Request` in each forked child.
    """
    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    tmp = f"{path}.{os.getpid()}.tmp"
    listener.bind(tmp)
    listener.listen(16)
    os.replace(tmp, path)  # jobs connect only to a worker that is ready
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ)
    children: dict[int, socket.socket] = {}
    last = time.monotonic()
    try:
        while True:
            for key, _ in sel.select(POLL_S):
                if key.fileobj is listener:
                    conn, _ = listener.accept()
                    try:
                        msg, fds = _recv(conn, with_fds=True)
                    except OSError:
                        conn.close()
                        continue
                    why = _mismatch(mine, msg, fds)
                    if why:
                        for fd in fds:
                            os.close(fd)
                        print(f"worker: refused a job ({why}); it runs on its own",
                              file=sys.stderr, flush=True)
                        _send(conn, {"refused": why})
                        conn.close()
                        continue
                    pid = os.fork()
                    if pid == 0:
                        sel.close()
                        listener.close()
                        for other in children.values():
                            other.close()
                        conn.close()
                        req = Request(argv=msg["argv"], cwd=msg["cwd"], path0=msg["path0"],
                                      started=msg["started"], env=msg["env"])
                        _become_job(req, fds)
                        return req
                    for fd in fds:
                        os.close(fd)
                    print(f"worker: job {pid}: {' '.join(msg['argv'][1:3])}", file=sys.stderr,
                          flush=True)
                    _send(conn, {"pid": pid})
                    children[pid] = conn
                    sel.register(conn, selectors.EVENT_READ, pid)
                else:  # a job's connection readable: the job is gone; so goes its child
                    try:
                        os.kill(key.data, signal.SIGTERM)
                    except ProcessLookupError:
                        pass
                    sel.unregister(key.fileobj)
            while children:
                pid, status = os.waitpid(-1, os.WNOHANG)
                if pid == 0:
                    break
                conn = children.pop(pid, None)
                if conn is not None:
                    try:
                        _send(conn, {"exit": _exit_code(status)})
                    except OSError:
                        pass
                    if conn.fileno() in sel.get_map():
                        sel.unregister(conn)
                    conn.close()
                last = time.monotonic()
            if children:
                last = time.monotonic()
            if (parent and not _alive(parent)) or time.monotonic() - last > idle_s:
                return None
    finally:
        if os.getpid() == _WORKER_PID[0]:
            for pid in children:
                try:
                    os.kill(pid, signal.SIGTERM)
                except ProcessLookupError:
                    pass
            try:
                os.unlink(path)
            except FileNotFoundError:
                pass


_WORKER_PID = [os.getpid()]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def preload(names=PRELOAD) -> list[str]:
    """Import ``names`` (those that are installed); the ones imported."""
    import importlib

    done = []
    for name in names:
        try:
            importlib.import_module(name)
            done.append(name)
        except Exception:  # noqa: BLE001 - a library missing here is imported by its job, if at all
            pass
    return done


def socket_path(workdir: str) -> str:
    """A short path (a UNIX socket's is at most 107 bytes) for this Snakemake process's worker."""
    import hashlib
    import tempfile

    tag = hashlib.sha1(os.path.abspath(workdir).encode()).hexdigest()[:10]
    return os.path.join(tempfile.gettempdir(), f"socialnav-{os.getuid()}-{tag}-{os.getpid()}.sock")


# What Snakemake adds to the environment of a local job (its threads, its tmpdir resource).
THREAD_VARIABLES = ("OMP_NUM_THREADS", "GOTO_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
                    "OPENBLAS_NUM_THREADS", "VECLIB_MAXIMUM_THREADS")
TMP_VARIABLES = ("TEMP", "TEMPDIR", "TMP", "TMPDIR")


def job_environment(threads: int = 1) -> dict:
    """The environment Snakemake gives a local job of ``threads`` threads and the default
    tmpdir: the worker's own, so that such jobs match it (the BLAS libraries read the thread
    variables when they load; jobs of other thread counts run on their own)."""
    import tempfile

    return {**os.environ, **{k: str(threads) for k in THREAD_VARIABLES},
            **{k: tempfile.gettempdir() for k in TMP_VARIABLES}}


def start(python: str, log: str):
    """Start a worker for the jobs of this (Snakemake) process and point them at it
    (``$SOCIALNAV_WORKER``); the ``Popen``, or None where ``$SOCIALNAV_NO_WORKER`` is set."""
    import subprocess

    if os.environ.get(OFF):
        return None
    path = socket_path(os.getcwd())
    os.makedirs(os.path.dirname(log) or ".", exist_ok=True)
    with open(log, "ab") as err:
        proc = subprocess.Popen([python, "-m", "socialnav_moe.worker", "--socket", path,
                                 "--parent", str(os.getpid())], env=job_environment(),
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err)
    os.environ[ENV] = path
    return proc


def stop(proc) -> None:
    """Stop a worker that :func:`start` started (its running jobs are stopped with it)."""
    if proc is None:
        return
    proc.terminate()
    try:
        proc.wait(10)
    except Exception:  # noqa: BLE001 - it did not stop in time
        proc.kill()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m socialnav_moe.worker", description=__doc__.split("\n")[0])
    ap.add_argument("--socket", required=True, help="the UNIX socket's path")
    ap.add_argument("--parent", type=int, help="stop when this process (Snakemake) is gone")
    ap.add_argument("--idle", type=float, default=3600.0, help="stop after this many idle seconds")
    ap.add_argument("--no-preload", action="store_true", help="import nothing first")
    ap.add_argument("--entry", default="socialnav_moe.cli:main",
                    help="MODULE:FUNCTION a job runs, called with its arguments")
    args = ap.parse_args(argv)
    _WORKER_PID[0] = os.getpid()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))  # stop through serve's clean-up
    mine = fingerprint()
    t = time.perf_counter()
    loaded = [] if args.no_preload else preload()
    print(f"worker: {len(loaded)} libraries imported in {time.perf_counter() - t:.1f} s; "
          f"jobs on {args.socket}", file=sys.stderr, flush=True)
    req = serve(args.socket, mine, args.parent, args.idle)
    if req is None:
        return 0
    import importlib

    module, func = args.entry.split(":")
    return getattr(importlib.import_module(module), func)(req.argv[1:])


if __name__ == "__main__":
    raise SystemExit(main())
