"""The build server's forked child: one build, then exit.

Forked from the warm server before a request comes (the spare), it does
one tiny build to pay a build's first-use costs, then waits on its socket
pair. Given a request, it takes the caller's descriptors (SCM_RIGHTS),
folder, environment and umask, runs the command exactly as the CLI would,
sends the caller its exit code and the server its CPU time and peak
memory, and exits. So a build served here writes to the caller's terminal
or pipe itself, and nothing one build did survives into the next.
"""
from __future__ import annotations

import gc
import io
import json
import os
import signal
import socket
import sys
from pathlib import Path
from typing import Any, Callable, NoReturn

from .protocol import recv_msg, reply
from .warm import warm_build


def _cpu() -> tuple[float, int]:
    """CPU seconds of this process and its reaped children, and the largest
    resident set among them (KiB)."""
    import resource

    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime, max(me.ru_maxrss, kids.ru_maxrss)


def _warm_up(pair: socket.socket) -> None:
    """One tiny build in a temporary folder, then the ready byte: the server
    may hand this child a build now."""
    import shutil
    import tempfile

    d = tempfile.mkdtemp(prefix="himalaya-shaderc-warm-")
    try:
        warm_build(Path(d))
    finally:
        shutil.rmtree(d, ignore_errors=True)
    pair.sendall(b"R")


def _become_caller(req: dict[str, Any], stdio: list[int]) -> None:
    """Take the caller's stdin, stdout and stderr (with their encodings),
    environment, umask, argv and folder."""
    for i, fd in enumerate(stdio):
        os.dup2(fd, i)
        os.close(fd)
    enc = req.get("stdio") or {}
    sys.stdin = io.TextIOWrapper(io.FileIO(0, "r", closefd=False), encoding=enc.get("in"))
    sys.stdout = io.TextIOWrapper(io.FileIO(1, "w", closefd=False), encoding=enc.get("out"),
                                  errors=enc.get("out_errors"), line_buffering=os.isatty(1))
    sys.stderr = io.TextIOWrapper(io.FileIO(2, "w", closefd=False), encoding=enc.get("err"),
                                  errors="backslashreplace", line_buffering=True)
    os.environ.clear()
    os.environ.update(req["env"])
    os.umask(int(req["umask"]))
    sys.argv = ["himalaya-shaderc", *req["argv"]]
    from ..paths import forget_paths

    forget_paths()
    try:
        os.chdir(req["cwd"])
    except OSError as e:
        print(f"error: cannot enter the calling folder {req['cwd']}: {e.strerror}", file=sys.stderr)
        raise SystemExit(2) from None


def _exit_code(e: SystemExit) -> int:
    if e.code is None:
        return 0
    if isinstance(e.code, int):
        return e.code
    print(e.code, file=sys.stderr)
    return 1


def _finish(pair: socket.socket, conn: socket.socket | None, code: int, cpu0: float) -> NoReturn:
    """The exit code to the caller, CPU time and peak memory to the server; exit."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the build is over: a late Ctrl-C must not undo the exit
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except Exception:
            pass
    cpu, peak = _cpu()
    try:
        pair.sendall(json.dumps({"cpu_s": round(cpu - cpu0, 4), "peak_kb": peak}).encode() + b"\n")
    except OSError:
        pass
    if conn is not None:
        reply(conn, {"exit": code, "signal": None})
    os._exit(code)


def serve(pair: socket.socket, warm: bool, close_inherited: Callable[[], None]) -> NoReturn:
    """In a forked child: warm up (``warm``), wait for a build on ``pair``,
    become the caller's process and run the CLI; never returns.
    ``close_inherited`` closes what the server's descriptors left here."""
    code = 2
    conn: socket.socket | None = None
    cpu0 = 0.0
    try:
        for sig in (signal.SIGTERM, signal.SIGHUP, signal.SIGCHLD):
            signal.signal(sig, signal.SIG_DFL)
        interrupted: list[int] = []      # a Ctrl-C the caller sent before its build began here
        signal.signal(signal.SIGINT, lambda *_: interrupted.append(1))
        close_inherited()
        if warm:
            _warm_up(pair)
        try:
            req, fds = recv_msg(pair, maxfds=4)
        except (OSError, ValueError, ConnectionError):
            os._exit(0)                    # the server went away, or stopped: nothing to run
        if len(fds) != 4:
            os._exit(2)
        cpu0 = _cpu()[0]
        conn = socket.socket(fileno=fds[0])
        signal.signal(signal.SIGINT, signal.default_int_handler)
        if interrupted:
            raise KeyboardInterrupt
        gc.unfreeze()
        _become_caller(req, fds[1:])
        from ..cli import run

        run()
        code = 0
    except SystemExit as e:
        code = _exit_code(e)
    except KeyboardInterrupt:
        code = 130
    except BaseException:
        import traceback

        traceback.print_exc()
        code = 2
    finally:
        _finish(pair, conn, code, cpu0)
