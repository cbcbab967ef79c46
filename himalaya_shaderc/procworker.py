"""The worker side of the process pool (procpool.py): what a forked worker
runs, and how it dies with its parent."""
from __future__ import annotations

import os
import signal
import sys
from typing import TYPE_CHECKING, Any, Callable, NoReturn, Protocol

from .faults import FaultPlan

if TYPE_CHECKING:
    from multiprocessing.connection import Connection


class Worker(Protocol):
    """What runs in a worker process, made there by the pool's ``make``
    right after the fork. ``start`` gets the pool's start argument once and
    returns the ready report; ``run`` takes a task's payload and returns its
    result; ``close`` is called when the parent asks the worker to exit. An
    exception from ``make`` or ``start`` fails the worker's start."""

    def start(self, arg: Any) -> Any: ...

    def run(self, payload: Any) -> Any: ...

    def close(self) -> None: ...


def die_with_parent(parent: int) -> None:
    """In a fresh worker: the kernel SIGKILLs it when the thread that forked
    it ends; exits at once when the parent is already gone."""
    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent:      # it died before the signal was armed
        os._exit(1)


def limit_memory(extra: int) -> None:
    """In a fresh worker: cap its address space at what it inherited plus
    ``extra`` bytes, so that a runaway allocation fails here (MemoryError in
    Python, std::bad_alloc in C++) and takes only this worker down, not the
    machine. Linux only (it reads /proc); elsewhere no cap."""
    import resource

    try:
        with open("/proc/self/statm") as f:
            size = int(f.read().split()[0]) * os.sysconf("SC_PAGE_SIZE")
    except (OSError, ValueError):
        return
    _, hard = resource.getrlimit(resource.RLIMIT_AS)
    cap = size + extra if hard == resource.RLIM_INFINITY else min(size + extra, hard)
    resource.setrlimit(resource.RLIMIT_AS, (cap, hard))


def serve(conn: Connection, make: Callable[[], Worker], faults: FaultPlan, start: tuple[bool, Any]) -> None:
    """A worker's life: make and start the worker, then one task at a time
    until the parent says exit or goes away."""
    try:
        faults.starting()
        worker = make()
        given, arg = start
        if not given:
            msg = conn.recv()
            if msg is None:
                worker.close()
                return
            arg = msg[1]
        report = worker.start(arg)
    except EOFError:
        return
    except Exception as e:
        conn.send(("refused", str(e)))
        return
    conn.send(("ready", report))
    while True:
        try:
            msg = conn.recv()
        except EOFError:
            break
        if msg is None:
            break
        try:
            out = ("done", worker.run(msg[1]))
        except MemoryError:     # past limit_memory's cap: die as the C++ code's std::bad_alloc does
            os.abort()
        except Exception:
            import traceback

            out = ("raised", traceback.format_exc())
        conn.send(out)
    worker.close()


def leave(code: int, conn: Connection) -> NoReturn:
    """End a worker: its socket and standard streams closed first, so that
    the parent, and whoever reads the build's output, sees the end now, not
    once the kernel has freed the worker's memory (which comes first)."""
    for f in (sys.stdout, sys.stderr):
        try:
            f.flush()
        except (OSError, ValueError):
            pass
    try:
        conn.close()
    except OSError:
        pass
    os.closerange(0, 3)
    os._exit(code)


def unwind(signum: int, frame: Any) -> None:
    """A worker's SIGTERM: remove the temp files being written and exit at
    once. Raising instead would unwind from wherever the signal landed, and
    where Python swallows exceptions (a cffi callback, a weakref finalizer)
    the worker would print "Exception ignored" and go on."""
    from .cache.files import remove_in_flight

    remove_in_flight()
    os.closerange(0, 3)
    os._exit(1)
