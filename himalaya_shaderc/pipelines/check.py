"""Prove that pipelines build: compile -> reflect -> interface check ->
needs -> (cached?) -> worker processes on the chosen device, judged by the
validation layer.

A pipeline passes only when the interface check finds nothing, the driver
returns VK_SUCCESS and the validation layer reports no error.
"""
from __future__ import annotations

import dataclasses
import glob
import json
import os
import re
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable
from html import escape as _html_escape

import xxhash

from .. import __version__
from ..cache.store import CachedShaderCompiler, atomic_write
from ..compile import ShaderCompiler
from ..compile.types import CompileOptions
from ..errors import EnvironmentError_, UsageError
from ..config import did_you_mean
from .features import Needs, label, pipeline_needs
from .interface import check_interfaces
from .reflect import Reflection, Reflector
from .model import PipelineDesc, PipelineFile, RTPipelineDesc, ShaderRef

RESULT_FORMAT = 2
STATUSES = ("ok", "cached", "failed", "unsupported", "skipped")
# verdicts that depend only on the description, the SPIR-V, the driver and
# the tool, recorded so that an unchanged pipeline never reaches the driver
RECORDED = ("ok", "unsupported", "skipped")


@dataclasses.dataclass
class CheckSettings:
    options: CompileOptions
    cache_dir: Path
    engine: str = "glslang"
    device: str = "lavapipe"
    jobs: int = os.cpu_count() or 1
    only: tuple[str, ...] = ()
    timeout: float = 120.0
    use_cache: bool = True
    rules: Any = None              # the config's per-file rules (builder.rules.FileRules): their defines, target env


@dataclasses.dataclass
class PipelineResult:
    name: str
    kind: str
    status: str
    seconds: float = 0.0          # wall time in this run (compile excluded)
    driver_seconds: float = 0.0   # inside vkCreate*Pipelines
    messages: list[dict[str, str]] = dataclasses.field(default_factory=list)
    sbt: dict[str, Any] | None = None

    @property
    def reason(self) -> str:
        for m in self.messages:
            if m.get("severity") == "error" or self.status == "skipped":
                return (m.get("vuid", "") + " " if m.get("vuid") else "") + m["message"]
        return ""

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {"name": self.name, "kind": self.kind, "status": self.status,
                               "seconds": round(self.seconds, 6), "driver_seconds": round(self.driver_seconds, 6),
                               "messages": self.messages}
        if self.sbt is not None:
            out["sbt"] = self.sbt
        return out


@dataclasses.dataclass
class CheckReport:
    file: Path
    results: list[PipelineResult]
    seconds: float
    device: dict[str, Any] | None
    enabled: dict[str, Any] | None
    warnings: list[str]
    restarts: int = 0

    def count(self, status: str) -> int:
        return sum(1 for r in self.results if r.status == status)

    @property
    def return_code(self) -> int:
        return 1 if self.count("failed") or self.count("unsupported") else 0

    def to_json(self) -> dict[str, Any]:
        dev = None
        if self.device:
            dev = {k: self.device[k] for k in ("device_name", "driver_name", "driver_info", "api_version")
                   if k in self.device}
        return {"pipelines": [r.to_json() for r in self.results],
                "summary": {s: self.count(s) for s in STATUSES} | {
                    "seconds": round(self.seconds, 6),
                    "driver_seconds": round(sum(r.driver_seconds for r in self.results), 6),
                    "device": dev, "enabled": self.enabled, "warnings": self.warnings,
                    "worker_restarts": self.restarts}}

    def junit(self) -> str:
        """A JUnit XML report: one testcase per pipeline; valid XML 1.0
        whatever a name or message holds."""
        fails = self.count("failed")
        skips = self.count("unsupported") + self.count("skipped")
        lines = ['<?xml version="1.0" encoding="UTF-8"?>',
                 f'<testsuite name="himalaya-shaderc pipelines" tests="{len(self.results)}" failures="{fails}" '
                 f'skipped="{skips}" errors="0" time="{self.seconds:.3f}">']
        for r in self.results:
            lines.append(f'  <testcase classname="{escape(r.kind)}" name="{escape(r.name)}" time="{r.seconds:.3f}">')
            text = "\n".join((m.get("vuid", "") + " " + m["message"]).strip() for m in r.messages)
            if r.status == "failed":
                lines.append(f'    <failure message="{escape(r.reason or "failed")}">{escape(text)}</failure>')
            elif r.status in ("unsupported", "skipped"):
                lines.append(f'    <skipped message="{escape(r.reason or r.status)}"/>')
            lines.append("  </testcase>")
        lines.append("</testsuite>")
        return "\n".join(lines) + "\n"


# Characters XML 1.0 cannot hold at all, even escaped: written as \uXXXX instead.
_NOT_XML = re.compile("[^\t\n\r\x20-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def escape(text: str) -> str:
    """``text`` as XML 1.0 character data or attribute value."""
    return _html_escape(_NOT_XML.sub(lambda m: f"\\u{ord(m.group()):04x}", text))


def junit_error(file: Path | str, message: str) -> str:
    """A JUnit XML report for a description that could not be checked at
    all (exit 2): one failed testcase."""
    name = escape(str(file))
    return ('<?xml version="1.0" encoding="UTF-8"?>\n'
            '<testsuite name="himalaya-shaderc pipelines" tests="1" failures="1" skipped="0" errors="0" time="0.000">\n'
            f'  <testcase classname="description" name="{name}" time="0.000">\n'
            f'    <failure message="{escape(message)}">{escape(message)}</failure>\n'
            '  </testcase>\n</testsuite>\n')


def _msg(text: str, severity: str = "error", vuid: str = "") -> dict[str, str]:
    return {"severity": severity, "vuid": vuid, "message": text}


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


# ------------------------------------------------------------ fingerprints

def _stat_sig(path: str) -> list[Any]:
    try:
        st = os.stat(path)
        return [path, st.st_size, st.st_mtime_ns]
    except OSError:
        return [path, None]


def environment_fingerprint(device: str) -> str:
    """A digest of everything that decides which driver and layer a run
    gets: ICD and layer manifests and the libraries they name, the loader,
    the Vulkan and Mesa environment variables. Equal fingerprints mean the
    driver identity recorded last time still holds."""
    parts: list[Any] = [device, __version__]
    dirs = ["/usr/share/vulkan", "/etc/vulkan", "/usr/local/share/vulkan", os.path.expanduser("~/.local/share/vulkan")]
    for d in dirs:
        for manifest in sorted(glob.glob(f"{d}/*/*.json")):
            parts.append(_stat_sig(manifest))
            try:
                data = json.loads(Path(manifest).read_bytes())
                lib = (data.get("ICD") or data.get("layer") or {}).get("library_path")
                if lib:
                    parts.append(_stat_sig(lib if os.path.isabs(lib) else os.path.join(os.path.dirname(manifest), lib)))
            except (OSError, ValueError, AttributeError):
                pass
    for name in ("/lib/x86_64-linux-gnu/libvulkan.so.1", "/usr/lib/x86_64-linux-gnu/libvulkan.so.1"):
        parts.append(_stat_sig(os.path.realpath(name)))
    parts.append(sorted((k, v) for k, v in os.environ.items()
                        if k.startswith(("VK_", "MESA_", "LP_", "GALLIUM_", "__GLX", "NVIDIA_")) or k == "LD_LIBRARY_PATH"))
    return xxhash.xxh3_128_hexdigest(json.dumps(parts, sort_keys=True, default=str).encode())


def _desc_json(p: PipelineDesc, base: Path) -> Any:
    def conv(v: Any) -> Any:
        if isinstance(v, Path):
            try:
                return v.relative_to(base).as_posix()
            except ValueError:
                return str(v)
        if isinstance(v, dict):
            return {k: conv(x) for k, x in v.items()}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        return v
    return conv(dataclasses.asdict(p))


def result_key(p: PipelineDesc, base: Path, spirv_digests: dict[str, str], driver: dict[str, Any],
               needs: Needs) -> str:
    desc = _desc_json(p, base)
    desc.pop("line", None)
    blob = json.dumps({"format": RESULT_FORMAT, "tool": __version__, "kind": type(p).__name__, "desc": desc,
                       "spirv": {s.variant: spirv_digests[s.variant] for s in p.shaders()},
                       "driver": driver, "needs": needs.to_json()}, sort_keys=True, default=str)
    return xxhash.xxh3_128_hexdigest(blob.encode())


class ResultStore:
    """``<cache>/pipelines/``: passes by key, and the driver identity last
    seen for an environment fingerprint."""

    def __init__(self, cache_dir: Path) -> None:
        self.dir = cache_dir / "pipelines"

    def _read(self, path: Path) -> dict[str, Any] | None:
        try:
            d = json.loads(path.read_bytes())
            return d if isinstance(d, dict) and d.get("format") == RESULT_FORMAT else None
        except (OSError, ValueError):
            return None

    def _write(self, path: Path, data: dict[str, Any]) -> None:
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(path, json.dumps({"format": RESULT_FORMAT, **data}, sort_keys=True).encode())
        except OSError:
            pass   # a cache that cannot be written costs time, never correctness

    def driver(self, fingerprint: str) -> dict[str, Any] | None:
        d = self._read(self.dir / f"device-{fingerprint}.json")
        return d.get("driver") if d else None

    def set_driver(self, fingerprint: str, driver: dict[str, Any]) -> None:
        self._write(self.dir / f"device-{fingerprint}.json", {"driver": driver})

    def timings(self) -> dict[str, float]:
        """Driver seconds per pipeline name from earlier runs (scheduling hints only)."""
        d = self._read(self.dir / "timings.json")
        t = d.get("timings") if d else None
        return {k: float(v) for k, v in t.items() if isinstance(v, (int, float))} if isinstance(t, dict) else {}

    def set_timings(self, timings: dict[str, float]) -> None:
        self._write(self.dir / "timings.json", {"timings": timings})

    def lookup(self, key: str) -> dict[str, Any] | None:
        """The recorded verdict for ``key``: a pass or a device-decided one."""
        d = self._read(self.dir / key[:2] / f"{key}.json")
        return d if d is not None and d.get("status") in RECORDED else None

    def store(self, key: str, result: PipelineResult) -> None:
        self._write(self.dir / key[:2] / f"{key}.json",
                    {"name": result.name, "status": result.status, "driver_seconds": result.driver_seconds,
                     "messages": result.messages, "sbt": result.sbt, "created": time.time()})


def driver_identity(info: dict[str, Any]) -> dict[str, Any]:
    return {k: info[k] for k in ("device_name", "driver_id", "driver_name", "driver_info", "driver_version",
                                 "api_version", "vendor_id", "device_id")}


# ------------------------------------------------------------ the check

def check_pipelines(file: PipelineFile, settings: CheckSettings,
                    progress: Callable[[PipelineResult], None] | None = None) -> CheckReport:
    """Validate the selected pipelines of ``file``. Per-pipeline failures go
    into the report; a missing driver or layer raises EnvironmentError_."""
    start = time.perf_counter()
    chosen = select(file, settings.only)
    warnings: list[str] = []
    base = file.path.parent

    # 0. fork the Vulkan workers now, before any thread starts, so that
    # instance creation overlaps compiling; not when every result may be
    # cached, since a cached run must not touch the driver.
    store = ResultStore(settings.cache_dir)
    fingerprint = environment_fingerprint(settings.device)
    known_driver = store.driver(fingerprint) if settings.use_cache else None
    hints = store.timings()
    pool = None
    if known_driver is None and chosen:
        pool = _pool(settings, _workers(chosen, hints, settings.jobs))

    # 1. compile every variant through the build cache
    compiler = ShaderCompiler(settings.options, engine=settings.engine)
    cached = CachedShaderCompiler(compiler, settings.cache_dir, settings.options.project_dir)
    variants: dict[str, ShaderRef] = {}
    for p in chosen:
        for s in p.shaders():
            variants.setdefault(s.variant, s)
    spirv: dict[str, bytes] = {}
    compile_errors: dict[str, list[dict[str, str]]] = {}
    reflector = Reflector(settings.cache_dir)
    reflections: dict[str, Reflection] = {}
    scalar: set[str] = set()

    def one(ref: ShaderRef) -> None:
        from ..builder.rules import with_flags
        from ..builder.runner import display, displayed

        opts = with_flags(settings.options, settings.rules.flags(ref.path) if settings.rules else None, ref.defines)
        res = cached.compile_from_file(ref.path, ref.stage, root=base, options=opts)
        if not res.ok:
            # paths as build names them: relative to the working folder
            compile_errors[ref.variant] = ([_msg(displayed(d).format()) for d in res.diagnostics]
                                           or [_msg(f"{display(ref.path)}: failed")])
            return
        spirv[ref.variant] = res.spirv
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
        reflections[ref.variant] = r
        if r.scalar_layout:
            scalar.add(ref.variant)

    with ThreadPoolExecutor(max_workers=max(1, settings.jobs)) as threads:
        list(threads.map(one, variants.values()))
    warnings += cached.warnings
    digests = {v: xxhash.xxh3_128_hexdigest(b) for v, b in spirv.items()}

    # 2. static checks and needs
    results: dict[str, PipelineResult] = {}
    needs: dict[str, Needs] = {}
    static_errors: dict[str, list[dict[str, str]]] = {}
    static_notes: dict[str, list[dict[str, str]]] = {}     # legal but ignored by Vulkan: kept with the result
    for p in chosen:
        errs = [m for s in p.shaders() for m in compile_errors.get(s.variant, [])]
        if errs:
            results[p.name] = PipelineResult(p.name, p.kind, "failed", messages=errs)
            continue
        findings = check_interfaces(p, reflections)
        static_errors[p.name] = [_msg(f.message, vuid="himalaya-shaderc-interface")
                                 for f in findings if f.severity == "error"]
        static_notes[p.name] = [_msg(f.message, f.severity, vuid="himalaya-shaderc-interface")
                                for f in findings if f.severity != "error"]
        needs[p.name] = pipeline_needs(p, reflections, scalar)

    # 3. a pipeline the static check failed is invalid usage, undefined
    # behaviour for a driver (lavapipe has crashed on it): never create it.
    # Then skip what passed before on this driver.
    todo: list[PipelineDesc] = []
    for p in chosen:
        if p.name in results:
            continue
        if static_errors[p.name]:
            results[p.name] = PipelineResult(p.name, p.kind, "failed",
                                             messages=static_errors[p.name] + static_notes[p.name])
            continue
        if known_driver is not None:
            hit = store.lookup(result_key(p, base, digests, known_driver, needs[p.name]))
            if hit is not None:
                # driver_seconds stays 0: the summary describes this run
                status = "cached" if hit["status"] == "ok" else hit["status"]
                results[p.name] = PipelineResult(p.name, p.kind, status, messages=list(hit.get("messages") or []),
                                                 sbt=hit.get("sbt"))
                continue
        todo.append(p)

    device_info: dict[str, Any] | None = None
    enabled: dict[str, Any] | None = None
    restarts = 0
    if todo:
        from .vulkan.pool import Task

        union = Needs()
        for p in todo:
            union = union | needs[p.name]
        count = _workers(todo, hints, settings.jobs)
        wp = pool or _pool(settings, count)
        pool = None
        try:
            ready = wp.start(union, count)
            if not ready.get("ok"):
                raise EnvironmentError_(f"cannot start Vulkan on device '{settings.device}': {ready.get('error')}",
                                        hint="run scripts/setup.sh (lavapipe, libvulkan1, vulkan-validationlayers), "
                                             "or choose another --device")
            device_info = ready["info"]
            enabled = ready["enabled"]
            warnings += [f"creating the device: {m['vuid']} {m['message']}".strip()
                         for m in ready.get("messages", []) if m.get("severity") == "error"]
            identity = driver_identity(device_info)
            store.set_driver(fingerprint, identity)
            unsupported = set(ready["unsupported"])
            tasks = []
            for i, p in enumerate(sorted(todo, key=lambda p: _estimate(p, hints), reverse=True)):
                lacking = sorted(needs[p.name].keys() & unsupported)
                required = [k for k in lacking if k in p.requires]
                if lacking:
                    # lacking something it requires: the renderer would not build it here
                    status, keys, sev = ("skipped", required, "info") if required else ("unsupported", lacking, "error")
                    r = PipelineResult(
                        p.name, p.kind, status,
                        messages=[_msg(f"device '{device_info['device_name']}' lacks {label(k)}", sev) for k in keys]
                        + static_notes[p.name])
                    if settings.use_cache:
                        store.store(result_key(p, base, digests, identity, needs[p.name]), r)
                    results[p.name] = r
                    continue
                spec_types = dict(reflections[p.shaders()[0].variant].spec_constants)
                payload = (p, {s.variant: spirv[s.variant] for s in p.shaders()}, spec_types)
                tasks.append(Task(i, p.name, payload))
            by_name = {p.name: p for p in todo}
            for task, res in wp.run(tasks):
                p = by_name[task.name]
                r = _result(p, res)
                r.messages += static_notes[p.name]
                if r.status == "ok" and settings.use_cache:
                    store.store(result_key(p, base, digests, identity, needs[p.name]), r)
                results[p.name] = r
                if r.status == "ok":
                    hints[p.name] = r.driver_seconds
                if progress:
                    progress(r)
            restarts = wp.restarts
            store.set_timings(hints)
        finally:
            wp.close()
    if pool is not None:
        pool.close()   # started early, nothing left to create
    ordered = [results[p.name] for p in chosen]
    return CheckReport(file.path, ordered, time.perf_counter() - start, device_info, enabled,
                       list(dict.fromkeys(warnings)), restarts)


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
        return PipelineResult(p.name, p.kind, "failed", seconds, messages=msgs + [_msg(res["crash"])])
    msgs += res.get("messages", [])
    if not res.get("ok"):
        msgs.append(_msg(res.get("error", "pipeline creation failed")))
        return PipelineResult(p.name, p.kind, "failed", seconds, res.get("seconds", 0.0), msgs)
    failed = any(m["severity"] == "error" for m in msgs)
    return PipelineResult(p.name, p.kind, "failed" if failed else "ok", seconds, res.get("seconds", 0.0), msgs,
                          res.get("sbt"))

