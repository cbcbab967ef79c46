"""Compiling a build's cache misses in parallel.

glslang and SPIRV-Tools release the GIL, but every compile also runs
Python (the includer callbacks, keys, ``.meta`` records, cache and output
writes), and with threads that half runs one at a time: -j2 gave x1.38 over
-j1 on the shared corpus. So once a build has found enough misses it forks
worker processes (a fork costs a few milliseconds) and streams the misses
to them while it goes on looking up the rest. A worker compiles, writes the
cache entry and the output, and sends back the report; the parent keeps
the manifest, the remote and the memory tier, so nothing but atomic file
writes is shared. A worker that dies (a compiler crash) fails only the
shader it was compiling: the shaders its worker had started are retried
one per fresh worker, the rest in a fresh pool. Few misses (a header edit),
and every batch of ``watch`` (warm already, with a watcher thread of its
own), compile on threads, no fork.
"""
from __future__ import annotations

import gc
import os
import sys
from typing import TYPE_CHECKING, Any, Callable, Generator, Iterator

from ..cache.compiler import CachedShaderCompiler, Prepared
from ..compile.types import CompileResult, Diagnostic

if TYPE_CHECKING:
    from concurrent.futures import Future

FORK_AT = 8      # misses found before worker processes pay for their start
CHUNK = 4        # misses per task sent to a worker
STARTED, FINISHED = 1, 2    # a miss's state in the shared map, so a dead worker's shader is known

# What a forked worker inherits.
_child: dict[str, Any] = {}

# Test hook (tests/test_workers.py): a worker compiling a shader of this
# file name kills itself with SIGSEGV, as a compiler crash would.
CRASH_HOOK = "HIMALAYA_SHADERC_TEST_COMPILE_CRASH"

Finish = Callable[[int, CompileResult], Any]     # (job index, result) -> ShaderReport
Lookup = Callable[[int], "Prepared | CompileResult"]   # job index -> a miss to compile, or its result


def _work(batch: list[tuple[int, Prepared | None]]) -> list[tuple[int, Any, bytes | None, dict[str, Any] | None,
                                                                    dict[str, int], list[str], bool]]:
    """In a worker: each miss (or each job not yet looked up, ``None``)
    compiled through the cache and written out."""
    cached: CachedShaderCompiler = _child["cached"]
    finish: Finish = _child["finish"]
    state = _child["state"]
    out = []
    crash = os.environ.get(CRASH_HOOK)
    for i, prep in batch:
        state[i] = STARTED
        before = dict(cached.disk.stats)
        nwarn = len(cached.disk.warnings)
        result = meta = None
        if prep is None:
            found = _child["lookup"](i)
            if isinstance(found, Prepared):
                prep = found
            else:
                result = found
        if prep is not None:
            if crash and prep.source.name == crash:
                import signal

                os.kill(os.getpid(), signal.SIGSEGV)
            result, meta = cached.compile_prepared(prep, share=False)
        assert result is not None       # a lookup gives a miss or its result
        report = finish(i, result)
        delta = {k: v - before.get(k, 0) for k, v in cached.disk.stats.items()}
        spirv = result.spirv if (meta is not None and _child["share"]) else None
        out.append((i, report, spirv, meta if spirv is not None else None, delta,
                    cached.disk.warnings[nwarn:], cached.disk.writable))
        state[i] = FINISHED
    return out


def _die_with(parent: int) -> None:
    """Worker initializer: the kernel SIGKILLs this worker when the build
    that forked it dies, however it dies (``kill -9`` included), so no
    worker outlives it holding its stdout and stderr open."""
    import signal

    if sys.platform.startswith("linux"):
        import ctypes

        PR_SET_PDEATHSIG = 1
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent:      # it died before the signal was armed
        os._exit(1)


def _fork_pool(workers: int) -> Any:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    gc.collect()
    gc.freeze()      # the workers' collections then leave the inherited heap (and its pages) alone
    try:
        return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork"),
                                   initializer=_die_with, initargs=(os.getpid(),))
    finally:
        gc.unfreeze()


class MissCompiler:
    """Takes a build's misses one by one (``add``), then yields (job index,
    report, or None for a miss not started because ``stop()`` turned true)."""

    def __init__(self, cached: CachedShaderCompiler, finish: Finish, lookup: Lookup, jobs: int,
                 stop: Callable[[], bool], total: int) -> None:
        self.cached, self.finish, self.lookup, self.stop = cached, finish, lookup, stop
        self.total = total                      # job indices are below this
        self.workers = max(1, jobs)
        self.waiting: list[tuple[int, Prepared | None]] = []
        self.futures: set["Future[Any]"] = set()
        self.sent: dict["Future[Any]", list[tuple[int, Prepared | None]]] = {}
        self.pool: Any = None
        # A long-lived process (watch) keeps threads: its glslang is warm already, and it runs the
        # file watcher's own thread, which a fork would copy in whatever state it is in.
        self.forkable = (self.workers > 1 and hasattr(os, "fork") and cached.compiler.engine.in_process
                         and not cached.use_memory)

    @property
    def takes_unlooked(self) -> bool:
        """Workers are running and may look jobs up themselves (not with a
        remote: its connection is not to be shared with forked workers)."""
        return self.pool is not None and self.cached.remote is None

    def add(self, i: int, prep: Prepared | None) -> None:
        """A miss, or (``prep`` None, only when ``takes_unlooked``) a job to look up."""
        self.waiting.append((i, prep))
        if self.pool is None and self.forkable and len(self.waiting) >= FORK_AT:
            self._inherit()
            self.pool = _fork_pool(self.pool_size())
        if self.pool is not None and len(self.waiting) >= CHUNK:
            self._send()

    def pool_size(self) -> int:
        """-j, but no more processes than cores (a compile is CPU-bound:
        more only cost forks and memory) nor than jobs left to compile."""
        try:
            cores = len(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            cores = os.cpu_count() or 1
        return max(1, min(self.workers, cores, self.total))

    def _send(self) -> None:
        batch, self.waiting = self.waiting, []
        self._submit(batch)

    def results(self) -> Iterator[tuple[int, Any]]:
        if self.pool is None:
            yield from self._local(self.waiting)
            return
        if self.waiting:
            self._send()
        yield from self._from_processes()

    def _local(self, todo: list[tuple[int, Prepared | None]]) -> Iterator[tuple[int, Any]]:
        def one(item: tuple[int, Prepared | None]) -> tuple[int, Any]:
            i, prep = item
            assert prep is not None     # without a pool every miss was looked up (takes_unlooked)
            return i, (None if self.stop() else self.finish(i, self.cached.compile_prepared(prep)[0]))

        if self.workers > 1 and len(todo) > 1:
            from concurrent.futures import ThreadPoolExecutor     # not imported by a no-op

            with ThreadPoolExecutor(max_workers=min(self.pool_size(), len(todo))) as pool:
                yield from pool.map(one, todo)
        else:
            for item in todo:
                yield one(item)

    def _adopt(self, batch: list[Any]) -> Iterator[tuple[int, Any]]:
        cached = self.cached
        for i, report, spirv, meta, delta, warnings, writable in batch:
            for k, v in delta.items():
                cached.disk.stats[k] = cached.disk.stats.get(k, 0) + v
            for w in warnings:
                if w not in cached.disk.warnings:
                    cached.disk.warnings.append(w)
            if not writable:
                cached.disk.writable = False
            if spirv is not None and meta is not None:
                cached.adopt(report.key, spirv, meta)
            yield i, report

    def _inherit(self) -> None:
        import mmap

        _child.update(cached=self.cached, finish=self.finish, lookup=self.lookup, state=_child.get("state") or mmap.mmap(-1, self.total),
                      share=self.cached.use_memory or self.cached.remote is not None)

    def _from_processes(self) -> Iterator[tuple[int, Any]]:
        try:
            lost = yield from self._drain()
        finally:
            self.pool.shutdown(wait=True, cancel_futures=True)
        # A worker died, and every task in flight with it. The shaders a
        # worker had started and not finished are the suspects: each gets a
        # worker of its own; the rest go through a fresh pool again.
        while lost:
            state = _child["state"]
            suspects = [t for t in lost if state[t[0]] == STARTED]
            rest = [t for t in lost if state[t[0]] != STARTED]
            for i, prep in suspects:
                if self.stop():
                    yield i, None
                    continue
                self.pool = _fork_pool(1)
                self._submit([(i, prep)])
                try:
                    if (yield from self._drain()):
                        found = prep if prep is not None else self.lookup(i)
                        yield i, self.finish(i, found if isinstance(found, CompileResult) else CompileResult(
                            found.source, found.stage, b"", [Diagnostic(
                                str(found.source), None, "error",
                                "the compiler crashed on this shader (its worker process died); "
                                "please report it with the shader attached")], [], [], key=found.key))
                finally:
                    self.pool.shutdown(wait=True)
            lost = []
            if rest:
                for i, _ in rest:
                    state[i] = 0
                self.pool = _fork_pool(min(self.pool_size(), len(rest)))
                for k in range(0, len(rest), CHUNK):
                    self._submit(rest[k:k + CHUNK])
                try:
                    lost = yield from self._drain()
                finally:
                    self.pool.shutdown(wait=True, cancel_futures=True)
        _child.clear()

    def _submit(self, batch: list[tuple[int, Prepared | None]]) -> None:
        f = self.pool.submit(_work, batch)
        self.futures.add(f)
        self.sent[f] = batch

    def _drain(self) -> Generator[tuple[int, Any], None, list[tuple[int, Prepared | None]]]:
        """Yield the results of every task in flight; return the misses of
        tasks lost to a dead worker."""
        from concurrent.futures.process import BrokenProcessPool

        from concurrent.futures import FIRST_COMPLETED, wait

        lost: list[tuple[int, Prepared | None]] = []
        while self.futures:
            finished, self.futures = wait(self.futures, return_when=FIRST_COMPLETED)
            for f in finished:
                batch = self.sent.pop(f)
                try:
                    got = f.result()
                except BrokenProcessPool:
                    lost += batch
                    continue
                yield from self._adopt(got)
            if self.stop():
                for f in self.futures:
                    f.cancel()
                for f in self.futures:
                    for i, _ in self.sent.pop(f):
                        yield i, None
                self.futures = set()
                for i, _ in lost:
                    yield i, None
                return []
        return lost
