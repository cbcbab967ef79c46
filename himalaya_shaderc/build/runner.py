"""Run a build: plan -> cached compiles on worker threads -> outputs -> report."""
from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any, Callable

from ..cache.store import CachedShaderCompiler, Prepared, file_digest, real_path
from ..compile import ShaderCompiler
from ..compile.types import CompileOptions, CompileResult, Diagnostic
from ..errors import EnvironmentError_
from .index import BuildIndex, fingerprint
from .outputs import (MANIFEST, depfile_text, manifest_bytes, needs_write, read_manifest, remove_debris,
                      remove_stale, write_if_changed)
from .plan import ShaderJob, discover, expand_permutations, scene_jobs


def display(path: Path | str) -> str:
    """A path as the user would type it: relative to the cwd when inside it."""
    text = os.fspath(path)
    if not os.path.isabs(text):
        try:
            text = os.path.realpath(text)
        except OSError:
            return str(path)
    cwd = _cwd()
    if text.startswith(cwd) and text[len(cwd):len(cwd) + 1] == "/":
        return text[len(cwd) + 1:]
    real = real_path(text, _dir_memo)          # a path through a symlink to inside the cwd
    if real != text and real.startswith(cwd) and real[len(cwd):len(cwd) + 1] == "/":
        return real[len(cwd) + 1:]
    return text if text != cwd else "."


_cwd_memo: dict[str, str] = {}
_dir_memo: dict[str, str] = {}     # folder -> its realpath, for display()


def forget_paths() -> None:
    """Drop what display() learnt of the file system (the build server
    does, before each build it forks)."""
    _cwd_memo.clear()
    _dir_memo.clear()


def _cwd() -> str:
    """The real cwd, once per os.getcwd() value."""
    here = os.getcwd()
    real = _cwd_memo.get(here)
    if real is None:
        real = _cwd_memo[here] = os.path.realpath(here)
    return real


@dataclasses.dataclass
class BuildSettings:
    sources: list[Path]
    out_dir: Path
    cache_dir: Path
    options: CompileOptions
    engine: str = "glslang"
    jobs: int = os.cpu_count() or 1
    keep_going: bool = True
    check: bool = False
    depfile: bool = False
    scene: Path | None = None
    permutations: dict[str, dict[str, list[str]]] = dataclasses.field(default_factory=dict)
    max_size: int | None = 2 << 30
    remote: str | None = None             # redis://..., rediss://..., file://...
    remote_read_only: bool = False
    remote_timeout: float = 1.0
    remote_namespace: str = "himalaya-shaderc"


@dataclasses.dataclass
class ShaderReport:
    job: ShaderJob
    status: str                 # compiled | cached | failed
    seconds: float
    diagnostics: list[Diagnostic]
    output: Path
    changed: bool = False
    includes: list[Path] = dataclasses.field(default_factory=list)
    probes: list[Path] = dataclasses.field(default_factory=list)
    size: int = 0
    key: str | None = None
    baseline_size: int | None = None   # the profile's default flags, when --strip/--optimize changed them

    def to_json(self) -> dict[str, Any]:
        out = {"source": display(self.job.source), "stage": self.job.stage.value, "status": self.status,
               "output": display(self.output), "seconds": round(self.seconds, 6), "bytes": self.size,
               "key": self.key,
               "diagnostics": [_diag_json(d) for d in self.diagnostics]}
        if self.job.defines:
            out["defines"] = {n: v for n, v in self.job.defines}
        if self.baseline_size is not None:
            out["bytes_saved"] = self.baseline_size - self.size
        return out


def _diag_json(d: Diagnostic) -> dict[str, Any]:
    j = d.to_json()
    if d.file:
        j["file"] = display(d.file)
    j["included_from"] = [display(link.rsplit(":", 1)[0]) + (":" + link.rsplit(":", 1)[1] if ":" in link else "")
                          for link in d.chain]
    return j


@dataclasses.dataclass
class BuildReport:
    shaders: list[ShaderReport]
    seconds: float
    removed: list[str]
    warnings: list[str]
    check_changes: list[str]
    manifest_changed: bool
    identical: list[list[str]] = dataclasses.field(default_factory=list)   # outputs with the same SPIR-V
    same_as: dict[str, str] = dataclasses.field(default_factory=dict)      # --scene: output -> the one written (displayed)

    def count(self, status: str) -> int:
        return sum(1 for s in self.shaders if s.status == status)

    @property
    def failed(self) -> int:
        return self.count("failed")

    @property
    def return_code(self) -> int:
        if self.failed:
            return 1
        if self.check_changes:
            return 1
        return 0

    @property
    def bytes(self) -> int:
        return sum(s.size for s in self.shaders if s.status != "failed")

    @property
    def bytes_saved(self) -> int | None:
        """Bytes saved by --strip / --optimize against the profile's default
        flags (None when the defaults were used)."""
        base = [s for s in self.shaders if s.baseline_size is not None]
        if not base:
            return None
        return sum(s.baseline_size - s.size for s in base)  # type: ignore[operator]

    def to_json(self) -> dict[str, Any]:
        return {"shaders": [s.to_json() for s in self.shaders],
                "summary": {"compiled": self.count("compiled"), "cached": self.count("cached"),
                            "failed": self.failed, "seconds": round(self.seconds, 6),
                            "bytes": self.bytes, "bytes_saved": self.bytes_saved,
                            "removed": [display(r) for r in self.removed],
                            "identical_variants": self.identical,
                            "would_change": self.check_changes, "warnings": self.warnings}}


def make_compiler(settings: BuildSettings, long_lived: bool = False) -> CachedShaderCompiler:
    """The cached compiler of a build; ``long_lived`` (watch) keeps the
    memory tier, which a one-shot build never reads twice."""
    compiler = ShaderCompiler(settings.options, engine=settings.engine)
    remote = None
    memory = long_lived
    if settings.remote:
        from ..cache.remote import RemoteError, open_remote
        from ..cache.store import RemoteTier

        try:
            remote = RemoteTier(open_remote(settings.remote, settings.remote_namespace, settings.remote_timeout),
                                settings.remote_read_only)
        except RemoteError as e:
            from ..cache.remote import redact

            compiler.warnings.append(f"remote cache {redact(settings.remote)} unusable ({e}); building locally")
    return CachedShaderCompiler(compiler, settings.cache_dir, settings.options.project_dir, remote, memory=memory)


def plan_jobs(settings: BuildSettings) -> list[ShaderJob]:
    """Every job of a full build of ``settings`` (scene, or tree + permutations)."""
    if settings.scene is not None:
        return scene_jobs(settings.scene)
    excluded = [settings.out_dir.resolve(), settings.cache_dir.resolve()]
    return expand_permutations(discover(settings.sources, excluded), settings.permutations)


def run_build(settings: BuildSettings, cached: CachedShaderCompiler | None = None,
              progress: Callable[[ShaderReport], None] | None = None,
              jobs_override: list[ShaderJob] | None = None,
              universe: list[ShaderJob] | None = None) -> BuildReport:
    """Build every shader of ``settings`` (or only ``jobs_override``). With
    ``universe`` (every job that exists now) the build is partial: outputs
    of universe jobs not rebuilt here keep their manifest entries, and only
    outputs of jobs outside the universe are removed. Per-shader failures
    go into the report; only environment problems raise."""
    start = time.perf_counter()
    out_dir = settings.out_dir.resolve()
    jobs = jobs_override if jobs_override is not None else plan_jobs(settings)
    cached = cached or make_compiler(settings)
    cached.new_run()
    if not settings.check:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise EnvironmentError_(f"cannot create output folder {display(out_dir)}: {e.strerror}",
                                    hint="choose a writable folder with -o") from e
        if not os.access(out_dir, os.W_OK):
            raise EnvironmentError_(f"output folder {display(out_dir)} is not writable",
                                    hint="fix its permissions or choose another with -o")
    old_manifest = read_manifest(out_dir)["outputs"]

    stop = False
    o = settings.options
    baseline = None
    if (o.optimize is not None and o.optimize != dataclasses.replace(o, optimize=None).effective_optimize) or \
            (o.strip is not None and o.strip != dataclasses.replace(o, strip=None).effective_strip):
        baseline = dataclasses.replace(o, optimize=None, strip=None)

    def options_of(job: ShaderJob) -> CompileOptions | None:
        if job.defines:
            return dataclasses.replace(settings.options, defines=settings.options.defines + job.defines)
        return None

    def finish(i: int, result: CompileResult) -> ShaderReport:
        """A compiled or cached result into its output (and depfile); runs
        in a compile worker for a miss."""
        job = jobs[i]
        output = out_dir / job.output_rel
        status = "failed" if not result.ok else ("cached" if result.cached else "compiled")
        report = ShaderReport(job, status, result.seconds, result.diagnostics, output, includes=result.includes,
                              probes=result.probes, size=len(result.spirv), key=result.key)
        if result.ok and baseline is not None:
            base_opts = dataclasses.replace(baseline, defines=baseline.defines + job.defines)
            b = cached.compile_from_file(job.source, job.stage, root=job.root, options=base_opts)
            if b.ok:
                report.baseline_size = len(b.spirv)
        if not result.ok:
            return report
        if settings.check:
            report.changed = needs_write(output, result.spirv)
        else:
            try:
                report.changed = write_if_changed(output, result.spirv)
                if settings.depfile:
                    deps = [display(job.source)] + [display(i) for i in result.includes]
                    try:
                        text = depfile_text(display(output), deps)
                    except ValueError as e:
                        report.diagnostics.append(Diagnostic(str(job.source), None, "warning",
                                                             f"depfile not written: {e}"))
                    else:
                        data = text.encode()
                        write_if_changed(Path(str(output) + ".d"), data)
                        report._dep_digest = file_digest(data)  # type: ignore[attr-defined]
            except OSError as e:
                report.status = "failed"
                report.diagnostics.append(Diagnostic(str(output), None, "error",
                                                     f"cannot write output: {e.strerror}"))
        # the manifest needs only the digest: holding 10,000 modules until the end cost ~100 MB
        report._digest = (file_digest(result.spirv), len(result.spirv))  # type: ignore[attr-defined]
        return report

    def stopped(job: ShaderJob) -> ShaderReport:
        return ShaderReport(job, "failed", 0.0, [Diagnostic(str(job.source), None, "error",
                            "not built: --fail-fast stopped the build")], out_dir / job.output_rel)

    # 1. Served by the build index (a stat per file, nothing read), or by
    #    the content-hash cache; a miss goes to the compile workers.
    index = None
    run_start_ns = time.time_ns()
    if jobs_override is None and not cached.use_memory and baseline is None:
        # (with --strip/--optimize overriding the profile each shader is also
        # built with the defaults, for bytes_saved: nothing to serve from here)
        index = BuildIndex.load(cached.disk.dir.resolve(), out_dir, _fingerprint(settings, cached))
    reports: list[ShaderReport | None] = [None] * len(jobs)
    served: list[str] = []          # keys served by the index (their LRU clock)

    def done(i: int, r: ShaderReport) -> None:
        nonlocal stop
        reports[i] = r
        if r.status == "failed" and not settings.keep_going:
            stop = True
        if progress:
            progress(r)

    from .workers import MissCompiler

    def lookup(i: int) -> Prepared | CompileResult:
        """A job's cached result (or the result of a source that cannot be
        read), else the prepared miss."""
        job = jobs[i]
        prep = cached.prepare(job.source, job.stage, root=job.root, options=options_of(job))
        if isinstance(prep, CompileResult):
            return prep
        return cached.cached_result(prep) or prep

    misses = MissCompiler(cached, finish, lookup, settings.jobs, stop=lambda: stop, total=len(jobs))
    for i, job in enumerate(jobs):
        if stop:
            done(i, stopped(job))
            continue
        output = out_dir / job.output_rel
        if settings.scene is not None and old_manifest.get(job.output_rel, {}).get("same_as"):
            output = out_dir / old_manifest[job.output_rel]["same_as"]   # mapped to that output last time
        if index is not None:
            e = index.lookup(job, output, settings.depfile, cached._stat)
            if e is not None:
                incs, probes = index.includes(e)
                r = ShaderReport(job, "cached", 0.0, [], output, includes=incs, probes=probes,
                                 size=e["size"], key=e["key"])
                r._digest = (e["xxh3"], e["size"])  # type: ignore[attr-defined]
                if e.get("dep") is not None:
                    r._dep_digest = e["dep"][1]  # type: ignore[attr-defined]
                r._fast = True  # type: ignore[attr-defined]
                served.append(e["key"])
                done(i, r)
                continue
        if misses.takes_unlooked:
            misses.add(i, None)         # the workers look it up in parallel
            continue
        found = lookup(i)
        if isinstance(found, Prepared):
            misses.add(i, found)
        else:
            done(i, finish(i, found))

    # 2. Compile the misses (workers.py: forked processes once there are
    #    enough of them, else threads).
    for i, r in misses.results():
        done(i, stopped(jobs[i]) if r is None else r)
    reports = [r for r in reports if r is not None]
    groups: list[list[ShaderReport]] = []
    if any(r.job.defines for r in reports):     # only variants can be identical
        from .identical import identical_groups

        groups = identical_groups(reports)
    same_as = {}
    if settings.scene is not None:
        # one output per group; the manifest maps the others to it
        for g in groups:
            for r in g[1:]:
                same_as[r.job.output_rel] = g[0].job.output_rel
                r.output = out_dir / g[0].job.output_rel
                r.changed = False
                if getattr(g[0], "_dep_digest", None) is not None:
                    r._dep_digest = g[0]._dep_digest  # type: ignore[attr-defined]

    new_manifest: dict[str, Any] = {}
    if universe is not None:
        rebuilt = {j.output_rel for j in jobs}
        for j in universe:
            rel = j.output_rel
            if rel not in rebuilt and rel in old_manifest:
                new_manifest[rel] = old_manifest[rel]
    for r in reports:
        rel = r.job.output_rel
        digest = getattr(r, "_digest", None)
        if digest is not None and r.status != "failed":
            new_manifest[rel] = {"source": cached.rel(r.job.source), "stage": r.job.stage.value,
                                 "xxh3": digest[0], "size": digest[1]}
            if r.job.defines:
                new_manifest[rel]["defines"] = [list(d) for d in r.job.defines]
            if rel in same_as:
                new_manifest[rel]["same_as"] = same_as[rel]
        elif rel in old_manifest:
            new_manifest[rel] = old_manifest[rel]   # keep the last good output and its entry
    warnings_extra: list[str] = []
    keep = set(new_manifest)
    removed = remove_stale(out_dir, old_manifest, keep, settings.check)
    mbytes = manifest_bytes(new_manifest)
    manifest_path = out_dir / MANIFEST
    manifest_changed = needs_write(manifest_path, mbytes)
    mapped = [rel for rel in same_as if (out_dir / rel).exists()]    # written before the mapping
    check_changes: list[str] = []
    if settings.check:
        check_changes = sorted([r.job.output_rel for r in reports if r.changed] + removed + mapped
                               + ([MANIFEST] if manifest_changed else []))
    elif manifest_changed:
        try:
            write_if_changed(manifest_path, mbytes)
        except OSError as e:
            raise EnvironmentError_(f"cannot write {display(manifest_path)}: {e.strerror} (outputs written so far are "
                                    "complete; the next build rewrites the manifest)",
                                    hint="free disk space or choose another output folder with -o") from e
    if not settings.check:
        for rel in mapped:
            for path in (out_dir / rel, out_dir / (rel + ".d")):
                try:
                    path.unlink()
                except FileNotFoundError:
                    pass
                except OSError as e:
                    warnings_extra.append(f"cannot remove {display(path)}: {e.strerror}")
    if not settings.check and (manifest_changed or any(r.changed for r in reports)):
        remove_debris(out_dir, {out_dir} | {(out_dir / r.job.output_rel).parent for r in reports})
    if index is not None and not settings.check:
        touch = index.needs_touch(run_start_ns)
        if touch:
            for k in served:
                cached.disk.touch(k)
        records = [(r.job, r.output, r.key, r._digest[0], r._digest[1],  # type: ignore[attr-defined]
                    [str(p) for p in r.includes], [str(p) for p in r.probes], getattr(r, "_dep_digest", None))
                   for r in reports if r.status != "failed" and r.key and getattr(r, "_digest", None)
                   and not (settings.depfile and getattr(r, "_dep_digest", None) is None)]
        slow = any(not getattr(r, "_fast", False) for r in reports if r.status != "failed")
        if slow or touch or index.dirty_outputs or manifest_changed or set(index.jobs) != {rec[0].output_rel for rec in records}:
            index.write(run_start_ns, records, touch)
    warnings = list(dict.fromkeys(cached.warnings + warnings_extra))
    if groups and cached.disk.writable:
        from .identical import share_blobs

        share_blobs(cached.disk.dir, groups)
    _after_build(settings, cached, reports, time.perf_counter() - start, warnings)
    identical = [[display(out_dir / r.job.output_rel) for r in g] for g in groups]
    return BuildReport(reports, time.perf_counter() - start, removed, warnings, check_changes, manifest_changed,
                       identical, {display(out_dir / a): display(out_dir / b) for a, b in same_as.items()})


def _fingerprint(settings: BuildSettings, cached: CachedShaderCompiler) -> str:
    """Everything besides the files that decides a build's outputs."""
    from .. import __version__

    o = settings.options
    return fingerprint({"version": __version__, "identity": cached.compiler.identity, "target_env": o.target_env,
                        "profile": o.profile, "optimize": o.effective_optimize, "strip": o.effective_strip,
                        "defines": [list(d) for d in o.sorted_defines()],
                        "include_roots": [str(r) for r in o.include_roots], "project": str(cached.project_dir),
                        "depfile": settings.depfile})


def _after_build(settings: BuildSettings, cached: CachedShaderCompiler, reports: list[ShaderReport],
                 seconds: float, warnings: list[str]) -> None:
    """Log this run's cache counters; trim the cache when it outgrew max_size."""
    from ..cache import manage

    disk = cached.disk
    if not disk.writable or not disk.dir.is_dir():
        return
    record = {"command": "build", "shaders": len(reports), "seconds": round(seconds, 4), **disk.stats,
              "index_hits": sum(1 for r in reports if getattr(r, "_fast", False)),
              **getattr(cached, "remote_stats", {})}
    manage.log_run(disk.dir, record)
    if settings.max_size and disk.stats["stored"]:
        size = manage.total_size(disk.dir)
        if size > settings.max_size:
            got = manage.trim(disk.dir, settings.max_size)
            warnings.append(f"cache {disk.dir} held {size} bytes, over max_size {settings.max_size}: "
                            f"evicted {got['removed']} least recently used entries")
