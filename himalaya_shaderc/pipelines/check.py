"""Prove that pipelines build: compile -> reflect -> interface check ->
needs -> (cached?) -> worker processes on the chosen device, judged by the
validation layer.

A pipeline passes only when the interface check finds nothing, the driver
returns VK_SUCCESS and the validation layer reports no error. The result
types are in report.py, the result cache in results.py.
"""
from __future__ import annotations

import dataclasses
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable


from ..cache.compiler import CachedShaderCompiler
from ..cache.files import content_digest
from ..compile import ShaderCompiler
from ..compile.types import CompileOptions
from ..config import did_you_mean
from ..errors import EnvironmentError_, UsageError
from ..options import DEFAULT_DEVICE, DEFAULT_ENGINE
from ..paths import display
from .environment import environment_fingerprint
from .features import Needs, label, pipeline_needs
from .requirements import need_key, not_enabled, requirement_name
from . import layer
from .interface import Finding, check_interfaces, shader_key
from .raw import Ctx
from .model import PipelineDesc, PipelineFile, ShaderRef
from .reflect import Reflection, Reflector
from .report import CheckReport, PipelineResult, message
from .results import ResultStore, driver_identity, result_key

Messages = list[dict[str, str]]


@dataclasses.dataclass
class CheckSettings:
    options: CompileOptions
    cache_dir: Path
    engine: str = DEFAULT_ENGINE
    device: str = DEFAULT_DEVICE
    jobs: int = os.cpu_count() or 1
    only: tuple[str, ...] = ()
    timeout: float = 120.0
    use_cache: bool = True
    rules: Any = None              # the config's per-file rules (builder.rules.FileRules): their defines, target env
    session: Any = None            # a long-lived process's compile workers (builder.session.SessionWorkers)


def select(file: PipelineFile, only: tuple[str, ...]) -> list[PipelineDesc]:
    """The pipelines ``--only`` names; a name as written selects all its
    expansions (NAME selects NAME@1x, NAME@4x, ...)."""
    if not only:
        return list(file.pipelines)
    names = list(dict.fromkeys([p.name for p in file.pipelines] + [p.group for p in file.pipelines]))
    for n in only:
        if n not in names:
            raise UsageError(f"--only {n}: no such pipeline in {file.path.name}; "
                             f"{did_you_mean(n, names, 'pipelines')}")
    return [p for p in file.pipelines if p.name in only or p.group in only]


def check_pipelines(file: PipelineFile, settings: CheckSettings,
                    progress: Callable[[PipelineResult], None] | None = None) -> CheckReport:
    """Validate the selected pipelines of ``file``. Per-pipeline failures go
    into the report; a missing driver or layer raises EnvironmentError_."""
    start = time.perf_counter()
    run = _Run(file, settings)
    # 0. fork the Vulkan workers now, before any thread starts, so that
    # instance creation overlaps compiling; not when every result may be
    # cached, since a cached run must not touch the driver.
    pool = None
    if run.known_driver is None and run.chosen:
        pool = _pool(settings, _workers(run.chosen, run.hints, settings.jobs))
    compile_errors, scalar = run.compile_shaders()       # 1. every variant through the build cache
    static_errors = run.static_checks(compile_errors, scalar)   # 2. static checks and needs
    todo = run.not_decided(static_errors)                # 3. what is left for the driver
    if todo:
        run.on_device(todo, pool, progress)              # 4. create them in the workers
    elif pool is not None:
        pool.close()   # started early, nothing left to create
    ordered = [run.results[p.name] for p in run.chosen]
    return CheckReport(file.path, ordered, time.perf_counter() - start, run.device_info, run.enabled,
                       list(dict.fromkeys(run.warnings)), run.restarts, settings.options.target_env)


class _Run:
    """One check's state, filled phase by phase."""

    def __init__(self, file: PipelineFile, settings: CheckSettings) -> None:
        self.settings = settings
        self.file = file
        try:   # for the lines of the keys a finding names
            self.ctx = Ctx(file.path, file.path.read_text(encoding="utf-8", errors="replace"))
        except OSError:
            self.ctx = Ctx(file.path, "")
        self.chosen = select(file, settings.only)
        self.base = file.path.parent
        self.store = ResultStore(settings.cache_dir)
        self.fingerprint = environment_fingerprint(settings.device)
        self.known_driver = self.store.driver(self.fingerprint) if settings.use_cache else None
        self.hints = self.store.timings()
        self.warnings: list[str] = []
        self.spirv: dict[str, bytes] = {}
        self.digests: dict[str, str] = {}
        self.reflections: dict[str, Reflection] = {}
        self.results: dict[str, PipelineResult] = {}
        self.needs: dict[str, Needs] = {}
        self.notes: dict[str, Messages] = {}     # legal but ignored by Vulkan: kept with the result
        self.static: dict[str, Messages] = {}    # the static check's errors, by pipeline
        self.device_info: dict[str, Any] | None = None
        self.enabled: dict[str, Any] | None = None
        self.restarts = 0

    def compile_shaders(self) -> tuple[dict[str, Messages], set[str]]:
        """Compile and reflect every variant the chosen pipelines use.
        Returns (compile diagnostics by variant, the variants valid only
        with scalar block layout)."""
        settings, base = self.settings, self.base
        from ..builder.rules import with_flags
        from ..builder.runner import display, displayed
        from ..builder.workers import compile_each

        compiler = ShaderCompiler(settings.options, engine=settings.engine)
        # no memory tier: a check compiles each variant once, and its misses go to forked workers
        cached = CachedShaderCompiler(compiler, settings.cache_dir, settings.options.project_dir, memory=False)
        variants: dict[str, ShaderRef] = {}
        for p in self.chosen:
            for s in p.shaders():
                variants.setdefault(s.variant, s)
        refs = list(variants.values())
        opts_of = [with_flags(settings.options, settings.rules.flags(ref.path) if settings.rules else None,
                              ref.defines) for ref in refs]
        # every miss in the crash-isolating pool: a compiler that crashes fails only its pipelines
        built = compile_each(cached, [(ref.path, ref.stage, base, o) for ref, o in zip(refs, opts_of)],
                             settings.jobs, session=settings.session)
        compile_errors: dict[str, Messages] = {}
        reflector = Reflector(settings.cache_dir)
        scalar: set[str] = set()

        def one(i: int) -> None:
            ref, opts, res = refs[i], opts_of[i], built[i]
            if not res.ok:
                # paths as build names them: relative to the working folder
                compile_errors[ref.variant] = ([message(displayed(d).format()) for d in res.diagnostics]
                                               or [message(f"{display(ref.path)}: failed")])
                return
            self.spirv[ref.variant] = res.spirv
            env = opts.target_env

            def used(module: bytes) -> bytes:
                # Reflect what the code uses: an unoptimised (debug) module still
                # declares every resource of its headers, used or not.
                if opts.effective_optimize != "none":
                    return module
                return compiler.tools.optimize(module, env, "performance")[0] or module

            def scalar_only(module: bytes) -> bool:
                # valid only with scalar block layout: the device must enable
                # scalarBlockLayout (neither the layer nor spirv-val says so)
                return compiler.tools.validate_layout(module, env, scalar=False) is not None

            r = reflector.reflect(res.spirv, scalar_only, used)
            self.reflections[ref.variant] = r
            if r.scalar_layout:
                scalar.add(ref.variant)

        with ThreadPoolExecutor(max_workers=max(1, settings.jobs)) as threads:
            list(threads.map(one, range(len(refs))))
        self.warnings += cached.warnings
        self.digests = {v: content_digest(b) for v, b in self.spirv.items()}
        return compile_errors, scalar

    def static_checks(self, compile_errors: dict[str, Messages], scalar: set[str]) -> dict[str, Messages]:
        """Fail what did not compile; check the interfaces of the rest and
        work out their needs. Returns the interface errors by pipeline."""
        static_errors: dict[str, Messages] = {}
        for p in self.chosen:
            errs = [m | self._where(p, shader_key(p, s)) for s in p.shaders()
                    for m in compile_errors.get(s.variant, [])]
            if errs:
                self.results[p.name] = PipelineResult(p.name, p.kind, "failed", messages=errs)
                continue
            findings = check_interfaces(p, self.reflections)
            static_errors[p.name] = [self._placed(p, f) for f in findings if f.severity == "error"]
            self.notes[p.name] = [self._placed(p, f) for f in findings if f.severity != "error"]
            self.needs[p.name] = pipeline_needs(p, self.reflections, scalar)
            if self.file.enables is not None:   # the renderer enables only what it declares
                where = self._where(p, "enables") | {"line": self.ctx.top_line("enables")}
                static_errors[p.name] += [
                    message(f"the shaders need {label(k)}, which the renderer does not enable: add "
                            f'"{requirement_name(k)}" to enables', **where)
                    for k in not_enabled(self.needs[p.name], self.file.enables)]
        return static_errors

    def _placed(self, p: PipelineDesc, f: Finding) -> dict[str, Any]:
        """A finding as a message naming the pipeline, the key and its line."""
        return message(f.message, f.severity, **self._where(p, f.key))

    def _where(self, p: PipelineDesc, key: str) -> dict[str, Any]:
        line = self.ctx.key_line(key, p.line) if p.line is not None else None
        return {"pipeline": p.group or p.name, "key": key, "file": display(self.file.path), "line": line}

    def not_decided(self, static_errors: dict[str, Messages]) -> list[PipelineDesc]:
        """The pipelines the driver must see: not failed already, and not
        recorded for this driver."""
        # a pipeline the static check failed is invalid usage, undefined
        # behaviour for a driver (lavapipe has crashed on it): never create it.
        todo: list[PipelineDesc] = []
        for p in self.chosen:
            if p.name in self.results:
                continue
            if static_errors[p.name]:
                self.static[p.name] = static_errors[p.name]
                if not p.requires:
                    self.results[p.name] = self._static_verdict(p, [])
                    continue
                # gated by `requires`: a device lacking it skips the pipeline, error or not
                lacks = self.store.lacks(self.fingerprint) if self.known_driver is not None else {}
                if all(k.lstrip("!") in lacks for k in p.requires):
                    self.results[p.name] = self._static_verdict(
                        p, self._gate(p, {k for k, v in lacks.items() if v}, self.known_driver["device_name"]))
                else:
                    todo.append(p)   # the device decides; it is never created
                continue
            if self.known_driver is not None:
                hit = self.store.lookup(self._key(p, self.known_driver))
                if hit is not None:
                    # driver_seconds stays 0: the summary describes this run
                    status = "cached" if hit["status"] == "ok" else hit["status"]
                    self.results[p.name] = PipelineResult(p.name, p.kind, status,
                                                          messages=list(hit.get("messages") or []),
                                                          sbt=hit.get("sbt"))
                    continue
            todo.append(p)
        return todo

    def _static_verdict(self, p: PipelineDesc, gated: Messages) -> PipelineResult:
        """A pipeline the static check failed: skipped where its ``requires``
        keeps the renderer from building it (``gated``), else failed."""
        if gated:
            return PipelineResult(p.name, p.kind, "skipped", messages=gated)
        return PipelineResult(p.name, p.kind, "failed", messages=self.static[p.name] + self.notes[p.name])

    def _gate(self, p: PipelineDesc, lacks: set[str], device: str) -> Messages:
        """Why ``p``'s ``requires`` keeps the renderer from building it on a
        device lacking ``lacks``: what it requires and the device lacks, or
        what it is for devices without and the device has; empty when neither."""
        out = []
        for k in p.requires:
            if k.startswith("!") and k[1:] not in lacks:
                out.append(message(f"device '{device}' has {label(k[1:])}: the pipeline is for devices without it",
                                   "info", **self._where(p, need_key(p, k[1:]))))
            elif not k.startswith("!") and k in lacks:
                out.append(message(f"device '{device}' lacks {label(k)}", "info", **self._where(p, need_key(p, k))))
        return out

    def _key(self, p: PipelineDesc, driver: dict[str, Any]) -> str:
        return result_key(p, self.base, self.digests, driver, self.needs[p.name])

    def on_device(self, todo: list[PipelineDesc], pool: Any,
                  progress: Callable[[PipelineResult], None] | None) -> None:
        """Create ``todo`` in the worker pool (``pool`` if it was started
        early), record the verdicts, and close the pool."""
        union = Needs()
        for p in todo:
            union = union | self.needs[p.name]
        count = _workers(todo, self.hints, self.settings.jobs)
        wp = pool or _pool(self.settings, count)
        try:
            identity, unsupported = self._start(wp, union, count)
            tasks = self._tasks(todo, identity, unsupported)
            by_name = {p.name: p for p in todo}
            for task, res in wp.run(tasks):
                p = by_name[task.name]
                res["messages"] = [placed | self._where(p, placed["key"])
                                   for placed in (layer.place(m, p.kind) for m in res.get("messages", []))]
                r = _result(p, res)
                # a crash or a refused creation concerns the pipeline as a whole: its table
                r.messages = [m if m.get("key") else m | self._where(p, "name") for m in r.messages]
                r.messages += self.notes[p.name]
                if r.status == "ok" and self.settings.use_cache:
                    self.store.store(self._key(p, identity), r)
                self.results[p.name] = r
                if r.status == "ok":
                    self.hints[p.name] = r.driver_seconds
                if progress:
                    progress(r)
            self.restarts = wp.restarts
            self.store.set_timings(self.hints)
        finally:
            wp.close()

    def _start(self, wp: Any, union: Needs, count: int) -> tuple[dict[str, Any], set[str]]:
        """Start ``count`` workers on a device with ``union``. Returns (the
        driver identity, recorded for this environment; what the device lacks)."""
        ready = wp.start(union, count)
        if not ready.get("ok"):
            raise EnvironmentError_(f"cannot start Vulkan on device '{self.settings.device}': {ready.get('error')}",
                                    hint="run scripts/setup.sh (lavapipe, libvulkan1, vulkan-validationlayers), "
                                         "or choose another --device")
        self.device_info = ready["info"]
        self.enabled = ready["enabled"]
        self.warnings += [f"creating the device: {m['vuid']} {m['message']}".strip()
                          for m in ready.get("messages", []) if m.get("severity") == "error"]
        identity = driver_identity(ready["info"])
        lacks = set(ready["unsupported"])
        self.store.set_driver(self.fingerprint, identity, {k: k in lacks for k in union.keys()})
        return identity, lacks

    def _tasks(self, todo: list[PipelineDesc], identity: dict[str, Any], unsupported: set[str]) -> list[Any]:
        """The worker tasks, longest first; a pipeline needing what the
        device lacks gets its verdict here instead."""
        from .vulkan.pool import Task

        tasks = []
        for i, p in enumerate(sorted(todo, key=lambda p: _estimate(p, self.hints), reverse=True)):
            negated = {k[1:] for k in p.requires if k.startswith("!")}
            lacking = sorted((self.needs[p.name].keys() - negated) & unsupported)
            required = [k for k in lacking if k in p.requires]
            gated = self._gate(p, unsupported, identity["device_name"])
            if p.name in self.static:   # known invalid: judged by what it requires, never created
                self.results[p.name] = self._static_verdict(p, gated)
                continue
            if gated and not required:   # it is for devices without something this one has
                r = PipelineResult(p.name, p.kind, "skipped", messages=gated + self.notes[p.name])
                if self.settings.use_cache:
                    self.store.store(self._key(p, identity), r)
                self.results[p.name] = r
                continue
            if lacking:
                # lacking something it requires: the renderer would not build it here
                status, keys, sev = ("skipped", required, "info") if required else ("unsupported", lacking, "error")
                r = PipelineResult(
                    p.name, p.kind, status,
                    messages=[message(f"device '{identity['device_name']}' lacks {label(k)}", sev,
                                      **self._where(p, need_key(p, k))) for k in keys] + self.notes[p.name])
                if self.settings.use_cache:
                    self.store.store(self._key(p, identity), r)
                self.results[p.name] = r
                continue
            spec_types = {s.variant: dict(self.reflections[s.variant].spec_constants) for s in p.shaders()}
            payload = (p, {s.variant: self.spirv[s.variant] for s in p.shaders()}, spec_types)
            tasks.append(Task(i, p.name, payload))
        return tasks


# Creation costs on lavapipe from ../shared/notes/vulkan-python.md, used
# until a pipeline has been timed here; and what one more worker costs to
# start (instance + device with the validation layer).
DEFAULT_COST = {"graphics": 0.041, "compute": 0.003, "ray_tracing": 0.16}
WORKER_START_S = 0.06


def _estimate(p: PipelineDesc, hints: dict[str, float]) -> float:
    return hints.get(p.name, DEFAULT_COST[p.kind])


def _workers(pipelines: list[PipelineDesc], hints: dict[str, float], jobs: int) -> int:
    """As many workers as pay for their start: one more worker only when
    the driver work it takes over outweighs starting it."""
    work = sum(_estimate(p, hints) for p in pipelines)
    return max(1, min(jobs, len(pipelines), int(work / WORKER_START_S) or 1))


def _pool(settings: CheckSettings, count: int) -> Any:
    from .vulkan import driver  # noqa: F401  imported once here, inherited by the forked workers
    from .vulkan.pool import WorkerPool

    wp = WorkerPool(settings.device, settings.jobs, settings.timeout)
    wp.prestart(count)
    return wp


def _result(p: PipelineDesc, res: dict[str, Any]) -> PipelineResult:
    msgs: list[dict[str, str]] = []
    seconds = float(res.get("wall", 0.0))
    if "crash" in res:
        return PipelineResult(p.name, p.kind, "failed", seconds, messages=msgs + [message(res["crash"])])
    msgs += res.get("messages", [])
    if not res.get("ok"):
        msgs.append(message(res.get("error", "pipeline creation failed")))
        return PipelineResult(p.name, p.kind, "failed", seconds, res.get("seconds", 0.0), msgs)
    failed = any(m["severity"] == "error" for m in msgs)
    return PipelineResult(p.name, p.kind, "failed" if failed else "ok", seconds, res.get("seconds", 0.0), msgs,
                          res.get("sbt"))
