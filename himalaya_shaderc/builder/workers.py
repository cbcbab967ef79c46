"""Compiling a build's cache misses in parallel, each in a forked worker.

Every compile of an in-process engine runs in a worker process of the one
crash-isolating pool (procpool.py; forked, so a worker imports and loads
nothing anew): a compiler that crashes or aborts fails only the shader it
was compiling, and the pool forks a replacement for the rest, however few
the misses. A one-shot build forks its pool; ``watch`` keeps one pool for
its whole session (session.py), forked at start-up, so that a batch
pays no fork. A one-shot worker
compiles, writes the cache entry and the output, and sends back the
report; the parent keeps the manifest, the remote and the memory tier, so
nothing but atomic file writes is shared. Workers also run the Python half
of each compile (the includer callbacks, keys, ``.meta`` records, cache and
output writes) in parallel, which threads would run one at a time. Once a
build has found enough misses (FORK_AT) it forks its workers and streams
the misses to them while it goes on looking up the rest; fewer misses (a
leaf or header edit) are handed to workers once the lookups are done. A
subprocess engine (glslangValidator) is isolated already, and runs on
threads.

The first compile of each ``#version`` in a process builds glslang's
built-in symbol tables, for every stage, which costs as much as dozens of
compiles. So once a build has found enough misses to fork, the first
miss's tables are built on a thread while the parent goes on looking up
(the C call releases the GIL), and the workers are forked only once that
thread is done: every worker inherits them instead of building its own.
With few misses the parent builds them once the lookups are done, before
it forks.
"""
from __future__ import annotations

import os
import threading
from typing import TYPE_CHECKING, Any, Callable, Iterator, Sequence

from ..cache.compiler import CachedShaderCompiler, Prepared
from ..compile.types import CompileOptions, CompileResult, Diagnostic
from ..faults import NO_FAULTS, FaultPlan
from ..procpool import Failure, ProcessPool

if TYPE_CHECKING:
    from .session import Compiled, SessionWorkers

# Misses found before the workers are forked while lookups go on: streaming them early wins only
# when enough misses follow to repay forking -j workers before the last lookup.
FORK_AT = 32
AHEAD = 2        # jobs queued in a busy worker, so that it never waits for the parent

Finish = Callable[[int, CompileResult], Any]     # (job index, result) -> ShaderReport
Lookup = Callable[[int], "Prepared | CompileResult"]   # job index -> a miss to compile, or its result
# What a worker sends back for one job: (job index, report, SPIR-V and .meta for the parent's
# memory tier and remote or None, disk counters' change, new disk warnings, disk still writable)
Done = tuple[int, Any, "bytes | None", "dict[str, Any] | None", dict[str, int], list[str], bool]


class _Compiles:
    """In a worker process: one job at a time compiled through the cache
    and written out (a job not yet looked up, ``None``, is looked up first)."""

    def __init__(self, owner: MissCompiler) -> None:
        self.owner = owner

    def start(self, arg: Any) -> None:
        return None

    def run(self, item: tuple[int, Prepared | None]) -> Done:
        i, prep = item
        owner = self.owner
        cached = owner.cached
        before = dict(cached.disk.stats)
        nwarn = len(cached.disk.warnings)
        result = meta = None
        if prep is None:
            found = owner.lookup(i)
            if isinstance(found, Prepared):
                prep = found
            else:
                result = found
        if prep is not None:
            result, meta = owner.compile(prep, share=False)
        assert result is not None
        report = owner.finish(i, result)
        delta = {k: v - before.get(k, 0) for k, v in cached.disk.stats.items()}
        share = cached.use_memory or cached.remote is not None
        spirv = result.spirv if (meta is not None and share) else None
        return (i, report, spirv, meta if spirv is not None else None, delta, cached.disk.warnings[nwarn:],
                cached.disk.writable)

    def close(self) -> None:
        pass


def in_workers(cached: CachedShaderCompiler) -> bool:
    """Whether compiles of ``cached`` go to workers: an in-process engine
    where the system forks (a subprocess engine is isolated already)."""
    return hasattr(os, "fork") and cached.compiler.engine.in_process


def cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


class MissCompiler:
    """Takes a build's misses one by one (``add``), then yields (job index,
    report, or None for a miss not started because ``stop()`` turned true).
    ``faults`` is given to the worker processes (tests); ``limits`` are
    (seconds, bytes of address space) each compile in a worker may take:
    one that runs past either fails only its shader."""

    faults: FaultPlan = NO_FAULTS

    def __init__(self, cached: CachedShaderCompiler, finish: Finish, lookup: Lookup, jobs: int,
                 stop: Callable[[], bool], total: int, faults: FaultPlan | None = None,
                 limits: tuple[float | None, int | None] = (None, None),
                 session: "SessionWorkers | None" = None) -> None:
        self.cached, self.finish, self.lookup, self.stop = cached, finish, lookup, stop
        self.session = session
        self.limits = limits
        self.total = total                      # job indices are below this
        self.workers = max(1, jobs)
        if faults is not None:
            self.faults = faults
        self.waiting: list[tuple[int, Prepared | None]] = []
        self.sent: dict[int, Prepared | None] = {}
        self.pool: ProcessPool | None = None
        self.warming: threading.Thread | None = None    # the first miss's tables, built before the fork
        self.prewarmed = False
        self.lost: set[int] = set()             # the jobs whose worker died or overran, or that no worker took
        # Every compile of an in-process engine runs in a worker, where a crash fails only its
        # shader: a one-shot build forks a pool here; a session's pool (watch) is forked already.
        # A subprocess engine (glslangValidator) is isolated already.
        self.forkable = session is None and in_workers(cached) and not cached.use_memory

    def compile(self, prep: Prepared, share: bool = True) -> tuple[CompileResult, dict[str, Any] | None]:
        """Compile one miss through the cache: the foreign code (the fault
        plan's seam, ``CachedShaderCompiler.compiles``: it crashes or hangs
        there, on a thread or in a worker)."""
        return self.cached.compile_prepared(prep, share=share)

    @property
    def takes_unlooked(self) -> bool:
        """Workers are running and may look jobs up themselves (not with a
        remote: its connection is not to be shared with forked workers)."""
        return self.pool is not None and self.cached.remote is None

    def add(self, i: int, prep: Prepared | None) -> None:
        """A miss, or (``prep`` None, only when ``takes_unlooked``) a job to look up."""
        if self.pool is None:
            self.waiting.append((i, prep))
            if self.forkable and len(self.waiting) >= FORK_AT:
                if not self.prewarmed:
                    self._prewarm()
                if self.warming is None or not self.warming.is_alive():
                    self._fork()
            return
        self._submit(i, prep)
        self.pool.pump()        # a worker that finished gets its next job now

    def _prewarm(self) -> None:
        """Start building the first miss's tables on a thread, which
        ``_fork`` joins. Only for a build that forks: a few misses compile on
        threads, each of which builds the tables it needs anyway."""
        self.prewarmed = True
        engine = self.cached.compiler.engine
        first = next((p for _, p in self.waiting if p is not None), None)
        tables = engine.table_set(first.text) if first is not None else None
        if tables is None:
            return

        def warm() -> None:
            try:
                engine.prewarm(tables)
            except Exception:       # not loadable: the compiles that need it report why
                pass

        self.warming = threading.Thread(target=warm, name="himalaya-prewarm", daemon=True)
        self.warming.start()

    def _fork(self, size: int | None = None) -> None:
        if self.warming is not None:
            self.warming.join()     # a fork copies this thread only: no other may be running
        size = size or self.pool_size()
        self.pool = ProcessPool(lambda: _Compiles(self), size, timeout=self.limits[0], faults=self.faults, ahead=AHEAD,
                                memory=self.limits[1])
        self.pool.begin(None, size)
        waiting, self.waiting = self.waiting, []
        for item in waiting:
            self._submit(*item)

    def _fork_few(self) -> None:
        """Fewer misses than FORK_AT, all found: the libraries loaded and the
        first miss's tables built here, so that the workers inherit them
        instead of each doing it; then one worker per miss, up to ``pool_size``."""
        compiler = self.cached.compiler
        first = next((p for _, p in self.waiting if p is not None), None)
        tables = compiler.engine.table_set(first.text) if first is not None else None
        try:
            compiler.warm()     # the engine's and SPIRV-Tools' libraries, loaded once, not per worker
            if tables is not None:
                compiler.engine.prewarm(tables)
        except Exception:       # not loadable: the compiles that need it report why
            pass
        self._fork(min(self.pool_size(), len(self.waiting)))

    def _submit(self, i: int, prep: Prepared | None) -> None:
        assert self.pool is not None
        self.sent[i] = prep
        self.pool.submit(i, (i, prep))

    def pool_size(self) -> int:
        """-j, but no more processes than cores (a compile is CPU-bound:
        more only cost forks and memory) nor than jobs left to compile."""
        return max(1, min(self.workers, cores(), self.total))

    def results(self) -> Iterator[tuple[int, Any]]:
        if self.session is not None:
            yield from self._from_session(self.session)
            return
        if self.pool is None and self.prewarmed:
            self._fork()        # the lookups ended while the tables were being built
        elif self.pool is None and self.forkable and self.waiting:
            self._fork_few()
        if self.pool is None:
            yield from self._local(self.waiting)
            return
        try:
            yield from self._from_processes(self.pool)
        except KeyboardInterrupt:
            self.pool.stop()        # Ctrl-C: no worker leaves a half-written temp file behind
            raise
        except BaseException:
            self.pool.close(kill=True)
            raise
        self.pool.close()

    def _local(self, todo: list[tuple[int, Prepared | None]]) -> Iterator[tuple[int, Any]]:
        def one(item: tuple[int, Prepared | None]) -> tuple[int, Any]:
            i, prep = item
            assert prep is not None
            return i, (None if self.stop() else self.finish(i, self.compile(prep)[0]))

        if self.workers > 1 and len(todo) > 1:
            from concurrent.futures import ThreadPoolExecutor     # not imported by a no-op

            with ThreadPoolExecutor(max_workers=min(self.pool_size(), len(todo))) as pool:
                yield from pool.map(one, todo)
        else:
            for item in todo:
                yield one(item)

    def _from_session(self, session: "SessionWorkers") -> Iterator[tuple[int, Any]]:
        """The misses compiled by the session's workers; the pool outlives
        the batch (on Ctrl-C it is stopped: the process is ending)."""
        if not self.waiting:
            return
        pool = session.ready()
        for i, prep in self.waiting:
            assert prep is not None
            self.sent[i] = prep
            pool.submit(i, (i, prep))
        self.waiting = []
        try:
            yield from self._from_processes(pool, self._adopt_compiled)
        except KeyboardInterrupt:
            pool.stop()
            raise
        except BaseException:
            pool.cancel()
            for _ in pool.results():        # no result of this batch is left for the next one
                pass
            raise

    def _from_processes(self, pool: ProcessPool, adopt: Callable[[int, Any], Any] | None = None) -> Iterator[tuple[int, Any]]:
        adopt = adopt or (lambda i, done: self._adopt(done))
        for i, got in pool.results():
            assert isinstance(i, int)
            yield i, self._lost(i, got) if isinstance(got, Failure) else adopt(i, got)
            if self.stop():
                for j in pool.cancel():
                    yield j, None
                for j, _ in pool.results():     # running: their reports are dropped
                    yield j, None
                return

    def _merge(self, stats: dict[str, int], warnings: list[str], writable: bool) -> None:
        """A worker's cache counters, warnings and writability, into this process's disk tier."""
        disk = self.cached.disk
        for k, v in stats.items():
            disk.stats[k] = disk.stats.get(k, 0) + v
        for w in warnings:
            if w not in disk.warnings:
                disk.warnings.append(w)
        if not writable:
            disk.writable = False

    def _adopt(self, done: Done) -> Any:
        cached = self.cached
        _i, report, spirv, meta, delta, warnings, writable = done
        self._merge(delta, warnings, writable)
        if spirv is not None and meta is not None:
            cached.adopt(report.key, spirv, meta)
        return report

    def _adopt_compiled(self, i: int, compiled: "Compiled") -> Any:
        """A session worker's result: its counters and warnings merged, the
        entry into the memory tier and the remote, the output written here."""
        cached = self.cached
        result, meta, stats, warnings, writable = compiled
        self._merge(stats, warnings, writable)
        if meta is not None and result.key is not None:
            cached.adopt(result.key, result.spirv, meta)
        return self.finish(i, result)

    def _lost(self, i: int, why: Failure) -> Any:
        """The report of a job whose worker died, or that no worker took."""
        if why.kind == "raised":
            raise RuntimeError(f"a compile worker failed:\n{why.detail}")
        self.lost.add(i)
        prep = self.sent.get(i)
        found = prep if prep is not None else self.lookup(i)
        if isinstance(found, CompileResult):
            return self.finish(i, found)
        message = _failure_message(why, self.limits[1])
        return self.finish(i, CompileResult(found.source, found.stage, b"", [Diagnostic(
            str(found.source), None, "error", message)], [], [], key=found.key))


def _failure_message(why: Failure, memory: int | None) -> str:
    """What a shader whose worker was lost says: a time limit overrun, a
    crash (perhaps at the memory limit), or no worker at all."""
    if why.kind == "timeout":
        return (f"the compile ran past its time limit of {why.detail} s and was stopped; if the shader is "
                "meant to take that long, raise compile_timeout in the config")
    if why.kind != "crash":
        return f"no compile worker could start: {why.detail}"
    if memory is not None and why.detail == "signal SIGABRT":     # how an allocation past the cap ends
        return (f"the compiler crashed on this shader (signal SIGABRT), most likely at its memory limit "
                f"({memory >> 20} MiB of address space); if the shader needs more, raise compile_memory in the "
                "config, else please report it with the shader attached")
    return (f"the compiler crashed on this shader (its worker process died: {why.detail}); "
            "please report it with the shader attached")


# One compile through the cache: (source, stage, source root, options or None for the compiler's own)
Call = tuple[Any, Any, Any, "CompileOptions | None"]


def compile_each(cached: CachedShaderCompiler, calls: Sequence[Call], jobs: int,
                 limits: tuple[float | None, int | None] = (None, None),
                 session: "SessionWorkers | None" = None, lost: set[int] | None = None) -> list[CompileResult]:
    """The result of each of ``calls`` through the cache, in order, for the
    commands besides ``build`` (``pipelines``, ``reflect``, ``watch
    --pipelines``, ``--report-size``): the hits looked up here, the misses
    compiled by a MissCompiler, so in the crash-isolating pool (``session``:
    a long-lived process's, forked already). A compiler that crashes fails
    only its call, with a diagnostic naming the shader; ``lost`` gets the
    indices of such calls."""
    results: list[CompileResult | None] = [None] * len(calls)

    def lookup(i: int) -> Prepared | CompileResult:
        prep = cached.prepare(*calls[i])
        if isinstance(prep, CompileResult):
            return prep
        return cached.cached_result(prep) or prep

    misses = MissCompiler(cached, lambda i, result: result, lookup, jobs, stop=lambda: False, total=len(calls),
                          limits=limits, session=session)
    for i in range(len(calls)):
        found = lookup(i)
        if isinstance(found, CompileResult):
            results[i] = found
        else:
            misses.add(i, found)
    for i, result in misses.results():
        results[i] = result
    if lost is not None:
        lost |= misses.lost
    assert all(r is not None for r in results)
    return results      # type: ignore[return-value]
