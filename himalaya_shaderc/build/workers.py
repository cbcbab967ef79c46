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
shader it was compiling: the unfinished ones are retried one per fresh
worker. Few misses (a header edit) compile on threads, no fork.
"""
from __future__ import annotations

import gc
import os
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
from typing import Any, Callable, Iterator

from ..cache.store import CachedShaderCompiler, Prepared
from ..compile.types import CompileResult, Diagnostic

FORK_AT = 8      # misses found before worker processes pay for their start
CHUNK = 4        # misses per task sent to a worker

# What a forked worker inherits.
_child: dict[str, Any] = {}

Finish = Callable[[int, CompileResult], Any]     # (job index, result) -> ShaderReport


def _work(batch: list[tuple[int, Prepared]]) -> list[tuple[int, Any, bytes | None, dict[str, Any] | None,
                                                             dict[str, int], list[str], bool]]:
    cached: CachedShaderCompiler = _child["cached"]
    finish: Finish = _child["finish"]
    out = []
    for i, prep in batch:
        before = dict(cached.disk.stats)
        nwarn = len(cached.disk.warnings)
        result, meta = cached.compile_prepared(prep, share=False)
        report = finish(i, result)
        delta = {k: v - before.get(k, 0) for k, v in cached.disk.stats.items()}
        spirv = result.spirv if (meta is not None and _child["share"]) else None
        out.append((i, report, spirv, meta if spirv is not None else None, delta,
                    cached.disk.warnings[nwarn:], cached.disk.writable))
    return out


def _fork_pool(workers: int) -> Any:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    gc.collect()
    gc.freeze()      # the workers' collections then leave the inherited heap (and its pages) alone
    try:
        return ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("fork"))
    finally:
        gc.unfreeze()


class MissCompiler:
    """Takes a build's misses one by one (``add``), then yields (job index,
    report, or None for a miss not started because ``stop()`` turned true)."""

    def __init__(self, cached: CachedShaderCompiler, finish: Finish, jobs: int, stop: Callable[[], bool]) -> None:
        self.cached, self.finish, self.stop = cached, finish, stop
        self.workers = max(1, jobs)
        self.waiting: list[tuple[int, Prepared]] = []
        self.futures: set[Future[Any]] = set()
        self.sent: dict[Future[Any], list[tuple[int, Prepared]]] = {}
        self.pool: Any = None
        self.forkable = (self.workers > 1 and hasattr(os, "fork") and cached.compiler.engine.name == "glslang")

    def add(self, i: int, prep: Prepared) -> None:
        self.waiting.append((i, prep))
        if self.pool is None and self.forkable and len(self.waiting) >= FORK_AT:
            _child.update(cached=self.cached, finish=self.finish,
                          share=self.cached.use_memory or self.cached.remote is not None)
            self.pool = _fork_pool(self.workers)
        if self.pool is not None and len(self.waiting) >= CHUNK:
            self._send()

    def _send(self) -> None:
        batch, self.waiting = self.waiting, []
        f = self.pool.submit(_work, batch)
        self.futures.add(f)
        self.sent[f] = batch

    def results(self) -> Iterator[tuple[int, Any]]:
        if self.pool is None:
            yield from self._local(self.waiting)
            return
        if self.waiting:
            self._send()
        yield from self._from_processes()

    def _local(self, todo: list[tuple[int, Prepared]]) -> Iterator[tuple[int, Any]]:
        def one(item: tuple[int, Prepared]) -> tuple[int, Any]:
            i, prep = item
            return i, (None if self.stop() else self.finish(i, self.cached.compile_prepared(prep)[0]))

        if self.workers > 1 and len(todo) > 1:
            with ThreadPoolExecutor(max_workers=min(self.workers, len(todo))) as pool:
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

    def _from_processes(self) -> Iterator[tuple[int, Any]]:
        from concurrent.futures.process import BrokenProcessPool

        lost: list[tuple[int, Prepared]] = []
        try:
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
        finally:
            self.pool.shutdown(wait=True, cancel_futures=True)
            _child.clear()
        # a worker died: every task it had in flight is lost; one of their
        # shaders crashed it, so retry each alone in a fresh worker
        for i, prep in sorted(lost, key=lambda t: t[0]):
            if self.stop():
                yield i, None
                continue
            _child.update(cached=self.cached, finish=self.finish,
                          share=self.cached.use_memory or self.cached.remote is not None)
            pool = _fork_pool(1)
            try:
                yield from self._adopt(pool.submit(_work, [(i, prep)]).result())
            except BrokenProcessPool:
                yield i, self.finish(i, CompileResult(prep.source, prep.stage, b"", [Diagnostic(
                    str(prep.source), None, "error",
                    "the compiler crashed on this shader (its worker process died); "
                    "please report it with the shader attached")], [], [], key=prep.key))
            finally:
                pool.shutdown(wait=True)
                _child.clear()
