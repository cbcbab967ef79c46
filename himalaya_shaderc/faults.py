"""Faults injected on purpose, for tests: one plan passed to what runs
foreign code (procpool.py's workers) and to the atomic writer
(cache/files.py), as ninja passes a DiskInterface, instead of hooks read
from the environment. Production code passes ``NO_FAULTS``.

Standard library only: cache/ and every layer above it import this.
"""
from __future__ import annotations

import dataclasses
import os
import signal
import time
from pathlib import Path
from typing import BinaryIO


class StartRefused(Exception):
    """Raised in a worker whose fault plan forbids it to start."""


@dataclasses.dataclass(frozen=True)
class FaultPlan:
    """Faults a process injects on itself, for tests.

    A worker's code calls ``reached(name)`` just before it runs foreign code
    for ``name`` (a shader's file name, a pipeline's name), and ``starting()``
    when it starts. The atomic writer lets ``write`` put a temp file's bytes:
    with ``kill_at_write`` set, the process SIGKILLs itself half-way through
    its Nth write, after half the bytes reached the temp file (a writer
    killed mid-write); with ``stall_at_write``, it stops there for an hour
    instead (a writer an interrupt finds mid-write). A forked child counts
    its own writes from where the fork found the count.
    """

    crash_at: frozenset[str] = frozenset()   # reaching one, the worker dies by SIGSEGV (a crashing compiler or driver)
    hang_at: frozenset[str] = frozenset()    # reaching one, the worker sleeps an hour (a hung driver)
    abort_on: bytes = b""                    # reaching a source whose text holds it, the worker aborts (glslang's abort)
    refuse_start: bool = False               # every worker fails its start (a run that must start none)
    kill_at_write: int = 0                   # the write that SIGKILLs the process half-way (1 = first; 0 = none)
    kill_once: Path | None = None            # only the process that removes this file dies; the others go on
    kill_under: Path | None = None           # only writes into this folder count
    stall_at_write: int = 0                  # the write that stops half-way for an hour (a writer caught mid-write)
    _writes: list[int] = dataclasses.field(default_factory=lambda: [0], compare=False, repr=False)

    def starting(self) -> None:
        """Called as a worker starts: raises StartRefused if the plan says so."""
        if self.refuse_start:
            raise StartRefused("fault plan: a worker process was started")

    def reached(self, name: str, text: bytes = b"") -> None:
        """Called before a worker runs foreign code for ``name`` (a source's
        ``text`` where there is one): crash or hang there."""
        if self.abort_on and self.abort_on in text:
            os.abort()
        if name in self.crash_at:
            os.kill(os.getpid(), signal.SIGSEGV)
        if name in self.hang_at:
            time.sleep(3600)

    def write(self, f: BinaryIO, path: Path, data: bytes) -> None:
        """Write ``data``, bound for ``path``, to the open temp file ``f``
        (all of it, unless this is the write that kills the process)."""
        if self.kill_at_write or self.stall_at_write:
            if self.kill_under is None or Path(path).resolve().is_relative_to(self.kill_under.resolve()):
                self._writes[0] += 1
            n = self._writes[0]
            if n and n in (self.kill_at_write, self.stall_at_write) and self._armed():
                f.write(data[:len(data) // 2])
                f.flush()
                if n == self.kill_at_write:
                    os.kill(os.getpid(), signal.SIGKILL)
                time.sleep(3600)
        f.write(data)

    def _armed(self) -> bool:
        if self.kill_once is None:
            return True
        try:
            os.unlink(self.kill_once)        # one process wins the unlink
        except FileNotFoundError:
            return False
        return True


NO_FAULTS = FaultPlan()
