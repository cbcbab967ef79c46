"""The compile workers of a long-lived process (``watch``): one
crash-isolating pool forked at start-up, before any thread runs, and kept
for the whole session, so that a batch pays no fork. A compiler that
crashes fails only the shader it was compiling; the pool's fork server
(forking.py) forks its replacement, though watchfiles' thread runs by
then. A worker compiles and stores the cache entry; the parent adopts it
and writes the output, as it does a thread's result."""
from __future__ import annotations

from typing import Any

from ..cache.compiler import CachedShaderCompiler, Prepared
from ..compile.types import CompileResult
from ..faults import FaultPlan
from ..procpool import ProcessPool
from .workers import AHEAD, MissCompiler, cores, in_workers

__all__ = ["Compiled", "SessionWorkers"]

# What a session worker sends back for one miss: (result, .meta or None, disk counters' change,
# new disk warnings, disk still writable)
Compiled = tuple[CompileResult, "dict[str, Any] | None", dict[str, int], list[str], bool]


class _SessionCompiles:
    """In a session worker: one miss at a time compiled and stored in the
    disk cache; the parent adopts it and writes the output. The compile
    reads every file as it is now (the includer reads at compile time, and
    the stat and digest memos are dropped first), however long ago the
    worker was forked."""

    def __init__(self, cached: CachedShaderCompiler) -> None:
        self.cached = cached

    def start(self, arg: Any) -> None:
        return None

    def run(self, item: tuple[int, Prepared]) -> Compiled:
        _i, prep = item
        cached = self.cached
        cached.new_run()
        nwarn = len(cached.disk.warnings)
        result, meta = cached.compile_prepared(prep, share=False)
        return result, meta, dict(cached.disk.stats), cached.disk.warnings[nwarn:], cached.disk.writable

    def close(self) -> None:
        pass


class SessionWorkers:
    """The compile workers of a long-lived process (``watch``): one
    crash-isolating pool made once, before the process starts any thread
    (procpool.py's fork rule), and kept until ``close``. Its fork server
    forks the workers, the replacements of crashed ones too. ``warm``: a
    source whose glslang tables the workers inherit, built here first."""

    def __init__(self, cached: CachedShaderCompiler, jobs: int, limits: tuple[float | None, int | None],
                 warm: bytes | None = None, faults: FaultPlan | None = None) -> None:
        faults = faults if faults is not None else MissCompiler.faults
        compiler = cached.compiler
        try:
            compiler.warm()     # the engine's and SPIRV-Tools' libraries, loaded once, not per worker
            tables = compiler.engine.table_set(warm) if warm is not None else None
            if tables is not None:
                compiler.engine.prewarm(tables)
        except Exception:       # not loadable: the compiles that need it report why
            pass
        self.size = max(1, min(jobs, cores()))
        self.limits = limits
        self.pool = ProcessPool(lambda: _SessionCompiles(cached), self.size, timeout=limits[0],
                                faults=faults, ahead=AHEAD, memory=limits[1], fork_server=True)
        self.pool.begin(None, self.size)

    usable = staticmethod(in_workers)

    def ready(self) -> ProcessPool:
        """The pool, each worker that died since the last batch replaced."""
        self.pool.check()
        self.pool.spawn(self.size)
        return self.pool

    def close(self) -> None:
        self.pool.close(kill=True)
