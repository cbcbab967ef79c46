"""One crash-isolating pool of forked worker processes, for everything that
runs foreign code: the compilers of a build (builder/workers.py) and the
Vulkan driver of ``pipelines`` (pipelines/vulkan/pool.py), as Fossilize's
replayer master process does.

- Workers are forked, not spawned: nothing is re-imported, and a worker
  inherits what the parent prepared (compilers, caches, the driver module).
- Workers are forked by the fork rule (forking.py: only while no other
  thread runs); a long-lived process that runs threads makes its pool
  with ``fork_server=True`` before its first thread starts.
- A worker that dies (by a signal, or an exit) or overruns the pool's
  timeout fails only the task it was running: the pool yields a ``Failure``
  for that task, and forks a replacement when tasks are left. One dead
  worker never breaks the pool (as it does a ProcessPoolExecutor).
- Workers die with their parent: the kernel SIGKILLs a worker when the
  thread that forked it ends, however it ends (``kill -9`` included), so no
  worker outlives a build holding its stdout and stderr open.
- A worker runs one task at a time. The parent writes a large task only to
  an idle worker, which is reading, and sends small ones ahead (``ahead``)
  only as far as the socket holds them: the parent never blocks on a full
  socket while the worker blocks sending it a result.
- Faults are injected by a ``FaultPlan`` (faults.py) passed in, never read
  from the environment.

The messages on a worker's socket pair, parent to worker: ``("start",
arg)``, ``("task", payload)``, ``None`` (exit); worker to parent:
``("ready", report)``, ``("refused", message)``, ``("done", result)``,
``("raised", traceback)``.
"""
from __future__ import annotations

import dataclasses
import gc
import os
import pickle
import signal
import sys
import time
from collections import deque
from typing import TYPE_CHECKING, Any, Callable, Iterator

from . import forking
from .faults import NO_FAULTS, FaultPlan
from .forking import ForkServer, death, exit_later, flush_std, reap
from .procworker import Worker, die_with_parent, leave, limit_memory, serve, unwind

__all__ = ["Failure", "ProcessPool", "Worker"]

if TYPE_CHECKING:       # multiprocessing is imported when a pool forks: a no-op build never loads it
    import socket
    from multiprocessing.connection import Connection

START_TIMEOUT_S = 60.0
AHEAD_BYTES = 32 << 10   # the largest task sent ahead: a few of them fit any socket's buffer


@dataclasses.dataclass(frozen=True)
class Failure:
    """Why a task (or a worker's start) got no result. ``kind``: "crash"
    (the worker died: ``detail`` says how), "timeout" (``detail``: the
    limit, in seconds), "raised" (``detail``: the traceback), "refused" (the
    start raised: its message), "no_worker" (no worker could start:
    ``detail`` says why the last one could not)."""

    kind: str
    detail: str


@dataclasses.dataclass
class _Proc:
    pid: int
    conn: Connection
    state: str                          # "starting" or "ready"
    deadline: float | None              # of its start, or of the task it runs
    given: bool                         # it has the start argument
    tasks: deque[tuple[Any, bytes]] = dataclasses.field(default_factory=deque)   # sent: the first runs
    report: Any = None                  # its ready report


class ProcessPool:
    """Up to ``size`` forked workers, each made by ``make``. ``spawn`` forks
    them before the start argument is known; ``begin`` hands it over (to
    those and to every later fork); ``submit`` queues tasks, ``results``
    yields (key, result or Failure) as they finish. ``restarts`` counts the
    workers lost to a crash or timeout. ``memory``: bytes of address space
    each worker may add to what it inherits (None: no limit).
    ``fork_server``: every worker is forked by a fork server forked now
    (the fork rule in the module's docstring)."""

    def __init__(self, make: Callable[[], Worker], size: int, timeout: float | None = None,
                 faults: FaultPlan = NO_FAULTS, start_timeout: float = START_TIMEOUT_S, ahead: int = 0,
                 memory: int | None = None, fork_server: bool = False) -> None:
        self.make, self.size, self.timeout, self.faults = make, max(1, size), timeout, faults
        self.memory = memory
        self.ahead = ahead       # small tasks sent to a busy worker beforehand, so it never waits for the parent
        self.start_timeout = start_timeout
        self.procs: list[_Proc] = []
        self.queue: deque[tuple[Any, bytes]] = deque()        # (key, the pickled task)
        self.finished: deque[tuple[Any, Any]] = deque()
        self.started = False
        self.arg: Any = None
        self.restarts = 0
        self.last_start_failure: Failure | None = None
        self.server: ForkServer | None = None
        if fork_server:
            self.server = ForkServer(self.procs, self._fork_worker)

    def spawn(self, count: int) -> None:
        """Fork workers until there are ``count`` (at most ``size``)."""
        want = min(self.size, max(1, count))
        if len(self.procs) >= want:
            return
        reap()
        if self.server is not None:      # the server froze its heap when it was forked
            while len(self.procs) < want:
                self.procs.append(self._fork())
            return
        gc.collect()
        gc.freeze()      # the workers' collections then leave the inherited heap (and its pages) alone
        try:
            while len(self.procs) < want:
                self.procs.append(self._fork())
        finally:
            gc.unfreeze()

    def _fork(self) -> _Proc:
        if self.server is not None:
            pid, conn = self.server.fork()
            p = _Proc(pid, conn, "starting", time.monotonic() + self.start_timeout, False)
            if self.started:
                p.given = True
                try:
                    conn.send(("start", self.arg))
                except OSError:
                    pass         # it died already: _pump() sees the end-of-file
            return p
        pid, ours = self._fork_worker()
        return _Proc(pid, ours, "starting", time.monotonic() + self.start_timeout, self.started)

    def _fork_worker(self, close: tuple[socket.socket, ...] = ()) -> tuple[int, Connection]:
        """Fork one worker of this process (the pool's, or the fork
        server's): its pid and the parent's end of its socket."""
        from multiprocessing.connection import Pipe

        ours, theirs = Pipe(duplex=True)
        flush_std()
        parent = os.getpid()
        pid = forking.fork()
        if pid == 0:             # the worker: never returns
            code = 0
            try:
                die_with_parent(parent)
                if self.memory is not None:
                    limit_memory(self.memory)
                signal.signal(signal.SIGINT, signal.SIG_IGN)    # the parent handles Ctrl-C and stops us
                signal.signal(signal.SIGHUP, signal.SIG_IGN)    # and a hang-up, the same way
                signal.signal(signal.SIGTERM, unwind)          # ``stop``: a write in progress cleans up
                ours.close()
                for c in close:
                    c.close()
                for p in self.procs:
                    p.conn.close()
                serve(theirs, self.make, self.faults, (self.started, self.arg))
            except BaseException:
                code = 1
            finally:
                leave(code, theirs)
        theirs.close()
        return pid, ours

    def worker_pids(self) -> list[int]:
        """The process ids of the workers now in the pool."""
        return [p.pid for p in self.procs]

    def check(self) -> None:
        """Without waiting: notice the idle workers that died since their
        last task (a long-lived pool, between batches), so that no task is
        sent to one; ``spawn`` then replaces them."""
        from multiprocessing.connection import wait

        idle = [p for p in self.procs if p.state == "ready" and not p.tasks]
        ended = wait([p.conn for p in idle], 0.0)
        for p in [p for p in idle if p.conn in ended]:
            try:
                p.conn.recv()       # an idle worker sends nothing: this is its end-of-file
            except (EOFError, OSError):
                pass
            self._died(p)

    def begin(self, arg: Any, count: int) -> None:
        """Give every worker ``arg`` (forking up to ``count``, ending those
        beyond); they report ready in the background."""
        self.arg, self.started = arg, True
        for p in list(self.procs[min(self.size, max(1, count)):]):
            self._drop(p)
        for p in self.procs:
            if not p.given:
                p.given = True
                p.deadline = time.monotonic() + self.start_timeout
                try:
                    p.conn.send(("start", arg))
                except OSError:
                    pass         # it died already: _pump() sees the end-of-file
        self.spawn(count)

    def start(self, arg: Any, count: int) -> list[Any]:
        """``begin``, then wait until each worker is ready: its ready report,
        or a ``Failure`` for each worker that could not start (dropped)."""
        self.begin(arg, count)
        order = list(self.procs)
        while any(p.state == "starting" for p in self.procs):
            self._pump(None)
        return [p.report for p in order]

    def _drop(self, p: _Proc) -> None:
        if p in self.procs:
            self.procs.remove(p)
        try:
            os.kill(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        self._reaped(p.pid)
        p.conn.close()

    def _reaped(self, pid: int) -> str:
        """Reap a worker that is ending (by its parent: this process or the
        fork server): how it ended."""
        return death(pid) if self.server is None else self.server.death(pid)

    def submit(self, key: Any, payload: Any) -> None:
        """Queue one task (after ``begin``); an idle worker gets it at once."""
        assert self.started, "begin() hands the workers their start argument first"
        self.queue.append((key, pickle.dumps(("task", payload), pickle.HIGHEST_PROTOCOL)))
        self._dispatch()

    def pump(self) -> None:
        """Without waiting: collect what workers finished, give idle ones
        queued tasks (``results`` yields what was collected)."""
        self._pump(0.0)

    def results(self) -> Iterator[tuple[Any, Any]]:
        """(key, result or Failure) for every task submitted, as each finishes."""
        while True:
            while self.finished:
                yield self.finished.popleft()
            if not self.queue and not any(p.tasks for p in self.procs):
                return
            self._pump(None)

    def cancel(self) -> list[Any]:
        """Drop the tasks no worker has started; their keys."""
        keys = [k for k, _ in self.queue]
        self.queue.clear()
        return keys

    def _dispatch(self) -> None:
        for p in self.procs:
            while self.queue and p.state == "ready" and len(p.tasks) <= self.ahead:
                data = self.queue[0][1]
                if p.tasks and len(data) > AHEAD_BYTES:
                    break        # a busy worker's socket might not hold it: the parent would block
                p.tasks.append(self.queue.popleft())
                if len(p.tasks) == 1:
                    p.deadline = None if self.timeout is None else time.monotonic() + self.timeout
                try:
                    p.conn.send_bytes(data)
                except OSError:
                    break        # it died: _pump() sees the end-of-file
        if self.queue and not self.procs:
            why = self.last_start_failure.detail if self.last_start_failure else "no worker"
            while self.queue:
                key, _ = self.queue.popleft()
                self.finished.append((key, Failure("no_worker", why)))

    def _pump(self, timeout: float | None) -> None:
        """Wait up to ``timeout`` (None: until something happens) for a
        worker to answer, die or overrun its deadline; collect that."""
        self._dispatch()
        waiting = [p for p in self.procs if p.tasks or (p.state == "starting" and p.given)]
        if not waiting:
            return
        deadlines = [p.deadline for p in waiting if p.deadline is not None]
        if deadlines:
            left = max(0.0, min(deadlines) - time.monotonic())
            timeout = left if timeout is None else min(timeout, left)
        from multiprocessing.connection import wait

        ready = wait([p.conn for p in waiting], timeout)
        now = time.monotonic()
        for p in waiting:
            if p.conn in ready:
                self._receive(p)
            elif p.deadline is not None and now >= p.deadline:
                self._overrun(p)
        self._dispatch()

    def _receive(self, p: _Proc) -> None:
        try:
            kind, value = p.conn.recv()
        except (EOFError, OSError):
            self._died(p)
            return
        if kind == "ready":
            p.state, p.report, p.deadline = "ready", value, None
        elif kind == "refused":
            self._start_failed(p, Failure("refused", value))
        else:
            key, _ = p.tasks.popleft()
            self.finished.append((key, value if kind == "done" else Failure("raised", value)))
            p.deadline = None if self.timeout is None or not p.tasks else time.monotonic() + self.timeout

    def _start_failed(self, p: _Proc, why: Failure) -> None:
        p.report = self.last_start_failure = why
        self._drop(p)

    def _died(self, p: _Proc) -> None:
        self.procs.remove(p)
        reason = self._reaped(p.pid)
        p.conn.close()
        if p.state == "starting":
            p.report = self.last_start_failure = Failure("crash", reason)
            return
        self._lost(p, Failure("crash", reason))

    def _overrun(self, p: _Proc) -> None:
        if p.state == "starting":
            self._start_failed(p, Failure("timeout", f"{self.start_timeout:g}"))
            return
        self._drop(p)
        self._lost(p, Failure("timeout", f"{self.timeout:g}"))

    def _lost(self, p: _Proc, why: Failure) -> None:
        """A worker is gone: the task it ran fails, those sent ahead to it
        wait again, and a replacement is forked while tasks wait."""
        if p.tasks:
            self.finished.append((p.tasks.popleft()[0], why))
            self.queue.extendleft(reversed(p.tasks))
        self.restarts += 1
        if self.queue:
            self.spawn(len(self.procs) + 1)

    def stop(self, grace: float = 1.0) -> None:
        """End every worker now, as on Ctrl-C: each is asked to unwind
        (SIGTERM: an atomic write in progress removes its temp file) and
        killed if it has not exited within ``grace`` seconds (a compile in
        foreign code runs to its end first)."""
        from multiprocessing.connection import wait

        self.queue.clear()
        for p in self.procs:
            try:
                os.kill(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        end = time.monotonic() + grace
        for p in list(self.procs):
            while wait([p.conn], max(0.0, end - time.monotonic())):
                try:
                    p.conn.recv()       # a result it sent before the signal: dropped
                except (EOFError, OSError):
                    break
        self.close(kill=True)

    def close(self, kill: bool = False) -> None:
        """End every worker: at once (``kill``), or once it finished its task
        (results not yet taken are dropped) and closed its socket to exit."""
        self.queue.clear()
        from multiprocessing.connection import wait

        if not kill:
            for _ in self.results():
                pass
            for p in self.procs:
                try:
                    p.conn.send(None)
                except OSError:
                    pass
            end = time.monotonic() + 5.0
            for p in list(self.procs):
                while wait([p.conn], max(0.0, end - time.monotonic())):
                    try:
                        p.conn.recv()
                    except (EOFError, OSError):      # it is exiting: reaped once it has
                        self.procs.remove(p)
                        if self.server is None:
                            exit_later(p.pid)
                        else:
                            self.server.death(p.pid)
                        p.conn.close()
                        break
        for p in list(self.procs):
            self._drop(p)
        reap()
        if self.server is not None:
            self.server.close()
            self.server = None
