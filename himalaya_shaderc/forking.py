"""How this package forks: the fork rule, the one fork, and the fork
server of a process that runs threads.

- The fork rule: a process forks only while no other thread of it runs.
  A fork copies the calling thread only, so a lock another thread held
  (the allocator's, the import lock, a logging handler's) stays held
  forever in the child.
- ``fork`` is the package's one ``os.fork``: procpool.py forks its workers,
  and the fork server, through it (a test seam that checks the rule).
- A one-shot pool forks from the build's own thread, between its threads'
  lives (a thread that builds tables before the fork is joined first).
- A long-lived process that runs threads (``watch``, with watchfiles'
  thread) makes its pool with ``fork_server=True`` before its first thread
  starts: the pool forks a ``ForkServer`` at once, a process that never
  runs a thread, and every worker, the replacements of lost ones included,
  is forked by that server (as multiprocessing's forkserver does) and
  handed to the pool over a Unix socket.

Standard library only.
"""
from __future__ import annotations

import gc
import os
import signal
import sys
import time
from typing import TYPE_CHECKING, Any, Callable

from .procworker import die_with_parent

if TYPE_CHECKING:       # socket and multiprocessing load when a pool forks: a no-op build loads neither
    import socket
    from multiprocessing.connection import Connection


def fork() -> int:
    """``os.fork``; call it only by the fork rule (no other thread running)."""
    return os.fork()


def flush_std() -> None:
    """Flush stdout and stderr before a fork, or the child inherits the
    buffered text and writes it again."""
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (OSError, ValueError):
            pass


def death(pid: int) -> str:
    """Reap a child whose socket reached end-of-file: how it ended."""
    end = time.monotonic() + 2.0
    while True:
        got, status = os.waitpid(pid, os.WNOHANG)
        if got:
            break
        if time.monotonic() > end:      # it closed its socket and lives on: end it
            os.kill(pid, signal.SIGKILL)
            _, status = os.waitpid(pid, 0)
            break
        time.sleep(0.001)
    code = os.waitstatus_to_exitcode(status)
    if code < 0:
        try:
            return f"signal {signal.Signals(-code).name}"
        except ValueError:
            return f"signal {-code}"
    return f"exit code {code}"


EXITING: list[int] = []     # children that closed their socket on the way out, not yet reaped


def exit_later(pid: int) -> None:
    """A worker on its way out: reaped by a later ``reap``, at the latest
    when this process exits (so that its CPU time counts among ours, as
    ``time`` and the rusage of a parent's children report it)."""
    if not EXITING:
        import atexit

        atexit.unregister(reap)
        atexit.register(reap, True)
    EXITING.append(pid)


def reap(wait: bool = False) -> None:
    """Reap the workers in ``EXITING`` that have ended (``wait``: all of
    them, waiting as long as they take to end)."""
    for pid in list(EXITING):
        try:
            done = os.waitpid(pid, 0 if wait else os.WNOHANG)[0]
        except ChildProcessError:
            done = pid
        if done:
            EXITING.remove(pid)


ForkWorker = Callable[[tuple["socket.socket", ...]], "tuple[int, Connection]"]


class ForkServer:
    """A process forked now (call it by the fork rule) that forks workers on
    request with ``fork_worker`` (a pool's, closing the sockets given) and
    never runs a thread. It inherits this process as it is now (the worker
    factory, the loaded libraries), minus the sockets ``procs`` hold; its
    workers die with it, and it dies with the thread that made it.
    Requests on a Unix packet socket: ``fork`` (answered with the worker's
    pid and its socket) and ``death PID`` (the worker is reaped: answered
    with how it ended)."""

    def __init__(self, procs: list[Any], fork_worker: ForkWorker) -> None:
        import socket

        ours, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        flush_std()
        parent = os.getpid()
        gc.collect()
        gc.freeze()      # the workers' collections then leave the inherited heap (and its pages) alone
        try:
            pid = fork()
        except BaseException:
            gc.unfreeze()
            raise
        if pid == 0:             # the server: never returns
            code = 0
            try:
                die_with_parent(parent)
                signal.signal(signal.SIGINT, signal.SIG_IGN)     # the pool's process handles them
                signal.signal(signal.SIGHUP, signal.SIG_IGN)
                ours.close()
                for p in procs:
                    p.conn.close()
                procs.clear()
                _serve(theirs, fork_worker)
            except BaseException:
                code = 1
            finally:
                flush_std()
                os._exit(code)
        gc.unfreeze()
        theirs.close()
        self.pid, self.sock = pid, ours

    def fork(self) -> tuple[int, Connection]:
        """A new worker: its pid and this process's end of its socket."""
        import socket
        from multiprocessing.connection import Connection

        self.sock.send(b"fork")
        msg, fds, _, _ = socket.recv_fds(self.sock, 64, 1)
        if not msg or not fds:
            raise OSError("the compile workers' fork server is gone")
        return int(msg), Connection(fds[0])

    def death(self, pid: int) -> str:
        """Reap worker ``pid`` (SIGKILLed if it lives on): how it ended."""
        try:
            self.sock.send(b"death %d" % pid)
            return self.sock.recv(256).decode() or "an unknown way (the fork server is gone)"
        except OSError:
            return "an unknown way (the fork server is gone)"

    def close(self) -> None:
        """End the server; the workers it forked die with it."""
        self.sock.close()
        try:
            os.kill(self.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        os.waitpid(self.pid, 0)


def _serve(sock: socket.socket, fork_worker: ForkWorker) -> None:
    """The fork server's life: one request at a time until the pool's
    process closes the socket (or dies)."""
    import socket

    while True:
        msg = sock.recv(64)
        if not msg:
            return
        if msg == b"fork":
            pid, conn = fork_worker((sock,))
            socket.send_fds(sock, [str(pid).encode()], [conn.fileno()])
            conn.close()
        elif msg.startswith(b"death "):
            sock.send(death(int(msg[6:])).encode())
