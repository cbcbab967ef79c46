"""Faults injected on purpose, for tests: a plan passed to what runs
foreign code (procpool.py's workers), as ninja passes a DiskInterface,
instead of hooks read from the environment. Production code passes
``NO_FAULTS``."""
from __future__ import annotations

import dataclasses
import os
import signal
import time


class StartRefused(Exception):
    """Raised in a worker whose fault plan forbids it to start."""


@dataclasses.dataclass(frozen=True)
class FaultPlan:
    """Faults a worker injects on itself, for tests. A worker's code calls
    ``reached(name)`` just before it runs foreign code for ``name`` (a
    shader's file name, a pipeline's name)."""

    crash_at: frozenset[str] = frozenset()   # reaching one, the worker dies by SIGSEGV (a crashing compiler or driver)
    hang_at: frozenset[str] = frozenset()    # reaching one, the worker sleeps an hour (a hung driver)
    refuse_start: bool = False               # every worker fails its start (a run that must start none)

    def starting(self) -> None:
        if self.refuse_start:
            raise StartRefused("fault plan: a worker process was started")

    def reached(self, name: str) -> None:
        if name in self.crash_at:
            os.kill(os.getpid(), signal.SIGSEGV)
        if name in self.hang_at:
            time.sleep(3600)


NO_FAULTS = FaultPlan()
