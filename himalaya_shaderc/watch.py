"""Live rebuilds: debounced batches of file changes -> affected shaders ->
the build runner -> events.

Himalaya's hot-reload rule holds: a failing edit never replaces the last
good output (the runner keeps it), the fix rebuilds it.

Which shaders a batch affects:
- a shader source that changed, appeared or vanished (rename = both);
- every shader whose last compile read a changed file (reverse include graph);
- every shader whose last compile looked for a changed path and found
  nothing there (a new header that now shadows the one it used; ccache and
  sccache miss this, sccache#2766).

Every compile runs in the session's crash-isolating pool of forked workers
(builder/workers.py SessionWorkers), made by ``start`` before any thread
runs: a compiler that crashes fails only its shader (its last good output
kept) and watching goes on.

``batches`` wraps watchfiles (the Rust watcher) and is a generator with a
stop event; ``Watcher.apply`` takes any iterable of path sets, so tests feed
scripted batches without timing games.
"""
from __future__ import annotations

import dataclasses
import os
import re
import threading
import time
from pathlib import Path
from typing import Any, Iterable, Iterator

from .builder.plan import ShaderJob
from .builder.rules import with_flags
from .builder.runner import (BuildReport, BuildSettings, ShaderReport, diag_json, display, make_compiler,
                             plan_jobs, run_build)
from .builder.session import SessionWorkers
from .cache.compiler import CachedShaderCompiler
from .options import DEFAULT_DEVICE

# editor and tool debris that never triggers a build
IGNORED_NAME = re.compile(r"(^\.#|^#.*#$|~$|\.sw[a-p]$|\.swx$|^4913$|\.tmp$|\.bak$|\.orig$|^\.DS_Store$|"
                          r"\.kate-swp$|___jb_(tmp|old)___$|\.crswap$)")
SKIP_DIRS = {".git", ".hg", ".svn", "__pycache__", "node_modules", ".venv"}


@dataclasses.dataclass
class Event:
    """One line of watch output."""

    event: str                        # built | failed | removed | pipeline | error | batch
    source: str | None = None
    output: str | None = None
    seconds: float = 0.0
    diagnostics: list[dict[str, Any]] = dataclasses.field(default_factory=list)
    source_lines: list[str | None] = dataclasses.field(default_factory=list)   # each diagnostic's, for text
    changed: bool = False             # built: the output bytes changed
    extra: dict[str, Any] = dataclasses.field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        d = {"event": self.event, "source": self.source, "output": self.output, "seconds": round(self.seconds, 6),
             "diagnostics": self.diagnostics}
        if self.event == "built":
            d["changed"] = self.changed
        d.update(self.extra)
        return d


def ignored(path: str) -> bool:
    name = os.path.basename(path)
    return bool(IGNORED_NAME.search(name)) or any(part in SKIP_DIRS for part in Path(path).parts)


QUIET_MS = 8          # a batch starts once no change came for this long after its first one
BULK = 64             # a batch of this many changes or more (a branch switch, an unpacked
BULK_QUIET_MS = 50    # archive) also waits until none came for this long: a burst of writes
                      # can pause for a scheduler tick between two files


class _Either:
    """Set when either event is (watchfiles polls ``is_set``)."""

    def __init__(self, a: threading.Event, b: threading.Event) -> None:
        self.a, self.b = a, b

    def is_set(self) -> bool:
        return self.a.is_set() or self.b.is_set()


def batches(paths: list[Path], stop: threading.Event | None = None, quiet_ms: int = QUIET_MS,
            debounce_ms: int = 1600, exclude: list[Path] | None = None) -> Iterator[set[Path]]:
    """Batches of changed paths under ``paths``. A batch starts when
    ``quiet_ms`` passed after a change with no other change (longer for a
    bulk change, up to ``debounce_ms`` in all); what changes while the
    caller works on a batch is the next one. Stops when ``stop`` is set.

    watchfiles (the Rust watcher) runs on a thread of its own and queues
    its change sets, so it keeps collecting while the caller builds."""
    import queue

    import watchfiles

    excl = [str(e.resolve()) + os.sep for e in exclude or []]

    def keep(change: Any, path: str) -> bool:
        return not ignored(path) and not any((path + os.sep).startswith(e) for e in excl)

    roots = sorted({str(p.resolve()) for p in paths if p.exists()})
    if not roots:
        return      # watchfiles would watch the working directory
    stop = stop or threading.Event()
    done = threading.Event()
    changes: queue.SimpleQueue[set[Path]] = queue.SimpleQueue()

    def pump() -> None:
        try:
            for found in watchfiles.watch(*roots, watch_filter=keep, step=quiet_ms, debounce=debounce_ms,
                                          stop_event=_Either(stop, done), raise_interrupt=False,
                                          ignore_permission_denied=True):
                changes.put({Path(p) for _, p in found})
        finally:
            done.set()

    thread = threading.Thread(target=pump, name="watchfiles", daemon=True)
    thread.start()
    try:
        while not stop.is_set():
            try:
                batch = changes.get(timeout=0.1)
            except queue.Empty:
                if done.is_set():
                    return
                continue
            deadline = time.monotonic() + debounce_ms / 1000
            while True:
                try:
                    batch |= changes.get_nowait()
                    continue
                except queue.Empty:
                    pass
                wait = min(BULK_QUIET_MS / 1000, deadline - time.monotonic())
                if len(batch) < BULK or wait <= 0:
                    break
                try:
                    batch |= changes.get(timeout=wait)
                except queue.Empty:
                    break
            yield batch
    finally:
        done.set()
        thread.join(5)


class Watcher:
    """Keeps the build of ``settings`` up to date, one batch at a time."""

    def __init__(self, settings: BuildSettings, pipelines: Path | None = None, device: str = DEFAULT_DEVICE) -> None:
        self.settings = settings
        self.pipelines = pipelines
        self.device = device
        self.cached: CachedShaderCompiler = make_compiler(settings, long_lived=True)
        self.jobs: dict[str, ShaderJob] = {}           # by output rel
        self.deps: dict[str, set[Path]] = {}           # output rel -> files its last compile read
        self.probes: dict[str, set[Path]] = {}         # output rel -> paths it looked for and missed
        self._pipeline_state: dict[str, Any] = {}
        self.workers: SessionWorkers | None = None     # made by start(), before watchfiles' thread

    def watched_paths(self) -> list[Path]:
        s = self.settings
        paths = [p if p.is_dir() else p.parent for p in s.sources] + list(s.options.include_roots)
        if s.scene is not None:
            paths.append(s.scene.parent)
        if self.pipelines is not None:
            paths.append(self.pipelines.parent)
        return list(dict.fromkeys(p.resolve() for p in paths))

    def _record(self, reports: list[ShaderReport]) -> None:
        for r in reports:
            rel = r.job.output_rel
            if r.status != "failed" or r.includes:
                self.deps[rel] = {r.job.source.resolve(), *(p.resolve() for p in r.includes)}
                self.probes[rel] = {p.resolve() for p in r.probes}
            else:
                self.deps.setdefault(rel, {r.job.source.resolve()})

    def start(self) -> list[Event]:
        """The session's compile workers forked (call it before starting
        any thread: procpool.py's fork rule), then the full build."""
        if self.workers is None and SessionWorkers.usable(self.cached):
            s = self.settings
            try:
                jobs = plan_jobs(s)
                warm = jobs[0].source.read_bytes()[:8192] if jobs else None
            except Exception:    # the build below reports it
                warm = None
            self.workers = SessionWorkers(self.cached, s.jobs, (s.compile_timeout, s.compile_memory), warm)
        return self._run(None)

    def close(self) -> None:
        """End the session's compile workers."""
        if self.workers is not None:
            self.workers.close()
            self.workers = None

    def affected(self, changed: set[Path]) -> tuple[list[ShaderJob], list[ShaderJob]]:
        """(jobs to rebuild, every job that exists now) for a batch."""
        changed = {p.resolve() for p in changed}
        now = {j.output_rel: j for j in plan_jobs(self.settings)}
        todo: dict[str, ShaderJob] = {}
        for rel, j in now.items():
            if rel not in self.jobs:
                todo[rel] = j                                     # a new shader (or variant)
            elif self.deps.get(rel, set()) & changed or self.probes.get(rel, set()) & changed:
                todo[rel] = j
            elif j.source.resolve() in changed:
                todo[rel] = j
        return list(todo.values()), list(now.values())

    def apply(self, changed: set[Path]) -> list[Event]:
        """Rebuild what ``changed`` affects; remove outputs of vanished shaders."""
        return self._run(changed)

    def _run(self, changed: set[Path] | None) -> list[Event]:
        events: list[Event] = []
        t0 = time.perf_counter()
        try:
            if changed is None:
                universe = plan_jobs(self.settings)
                report = run_build(self.settings, self.cached, jobs_override=universe, universe=universe,
                                   session=self.workers)
            else:
                todo, universe = self.affected(changed)
                gone = [rel for rel in self.jobs if rel not in {j.output_rel for j in universe}]
                if not todo and not gone:
                    return self._pipeline_events(changed, []) if self.pipelines is not None else []
                report = run_build(self.settings, self.cached, jobs_override=todo, universe=universe,
                                   session=self.workers)
        except Exception as e:   # a folder that vanished, a permission problem: report, keep watching
            from .errors import HimalayaError

            msg = str(e) if isinstance(e, HimalayaError) else f"{type(e).__name__}: {e}"
            return [Event("error", diagnostics=[{"severity": "error", "message": msg}])]
        self.jobs = {j.output_rel: j for j in universe}
        for rel in [r for r in self.deps if r not in self.jobs]:
            self.deps.pop(rel, None)
            self.probes.pop(rel, None)
        self._record(report.shaders)
        for r in report.shaders:
            base = {"source": display(r.job.source), "output": display(r.output), "seconds": r.seconds,
                    "diagnostics": [diag_json(d) for d in r.diagnostics],
                    "source_lines": [d.source_line for d in r.diagnostics]}
            if r.status == "skipped":
                continue
            if r.status == "failed":
                events.append(Event("failed", **base, extra={"kept_last_good": r.output.exists()}))
            else:
                events.append(Event("built", **base, changed=r.changed))
        for rel in report.removed:
            events.append(Event("removed", output=display(self.settings.out_dir / rel)))
        for w in report.warnings:
            events.append(Event("error", diagnostics=[{"severity": "warning", "message": w}]))
        self.last_report: BuildReport = report
        self.last_seconds = time.perf_counter() - t0
        events.append(Event("batch", seconds=self.last_seconds,
                            extra={"rebuilt": sorted(display(r.job.source) for r in report.shaders),
                                   "changed_paths": len(changed) if changed is not None else None}))
        if self.pipelines is not None:
            events += self._pipeline_events(changed, report.shaders)
        return events

    # ------------------------------------------------------------ pipelines

    def _pipeline_fingerprints(self) -> tuple[Any, dict[str, Any]]:
        """The description and SPIR-V digest of every pipeline, to re-validate
        exactly those whose shaders or TOML part changed."""
        import xxhash

        from .builder.workers import compile_each
        from .pipelines.schema import load_pipeline_file

        assert self.pipelines is not None
        desc = load_pipeline_file(self.pipelines)
        base = desc.path.parent
        rules = self.settings.rules
        calls = []
        for p in desc.pipelines:
            for s in p.shaders():
                # change detection only: the build's own roots, so key and includer agree
                opts = with_flags(self.settings.options, rules.flags(s.path) if rules else None, s.defines)
                calls.append((s.path, s.stage, base, opts))
        unique = list(dict.fromkeys(calls))
        # in the session's workers: a compiler that crashes fails only the pipelines of its shader
        results = dict(zip(unique, compile_each(self.cached, unique, self.settings.jobs, session=self.workers)))
        prints: dict[str, Any] = {}
        at = 0
        for p in desc.pipelines:
            digests = []
            for _ in p.shaders():
                res = results[calls[at]]
                at += 1
                digests.append(xxhash.xxh3_64_hexdigest(res.spirv) if res.ok else "failed")
            prints[p.name] = (p, tuple(digests))
        return desc, prints

    def _pipeline_events(self, changed: set[Path] | None, reports: list[ShaderReport]) -> list[Event]:
        from .errors import HimalayaError
        from .pipelines.check import CheckSettings, check_pipelines

        assert self.pipelines is not None
        try:
            desc, prints = self._pipeline_fingerprints()
        except HimalayaError as e:
            return [Event("error", source=display(self.pipelines), diagnostics=[{"severity": "error",
                                                                                  "message": str(e)}])]
        names = tuple(n for n, fp in prints.items() if self._pipeline_state.get(n) != fp)
        self._pipeline_state = prints
        if not names:
            return []
        opts = dataclasses.replace(self.settings.options, include_roots=(desc.path.parent,))
        cs = CheckSettings(opts, self.settings.cache_dir, self.settings.engine, self.device,
                           self.settings.jobs, names, session=self.workers)
        try:
            rep = check_pipelines(desc, cs)
        except HimalayaError as e:
            return [Event("error", diagnostics=[{"severity": "error", "message": str(e)}])]
        return [Event("pipeline", source=r.name, seconds=r.seconds,
                      diagnostics=[{"severity": m["severity"], "message": m["message"], "vuid": m["vuid"]}
                                   for m in r.messages], extra={"status": r.status, "kind": r.kind})
                for r in rep.results]

    def run(self, source: Iterable[set[Path]]) -> Iterator[list[Event]]:
        """The start build, then one list of events per batch of ``source``
        (iterated only after the start build: its thread starts then);
        the workers end with the session."""
        try:
            yield self.start()
            for batch in source:
                self.cached.new_run()
                yield self.apply(batch)
        finally:
            self.close()
