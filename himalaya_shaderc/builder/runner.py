"""Run a build: plan -> cached compiles on worker threads -> outputs -> report."""
from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Any, Callable

from ..cache.store import CachedShaderCompiler, Prepared, file_digest
from ..compile import ShaderCompiler
from ..compile.types import CompileOptions, CompileResult, Diagnostic
from ..errors import EnvironmentError_
from ..paths import _cwd, display, display_text, forget_paths  # noqa: F401  (the build server calls runner.forget_paths)
from .index import BuildIndex, fingerprint
from .outputs import (MANIFEST, depfile_text, manifest_bytes, needs_write, read_manifest, remove_debris,
                      remove_stale, tree_deps, write_if_changed)
from ..stages import ShaderStage
from .plan import ShaderJob, discover, expand_permutations, job_options, scene_jobs, stageless_files
from .rules import FileRules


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
    werror: bool = False                  # a shader with a warning fails (keeps its last good output)
    depfile_absolute: bool = False        # depfile paths absolute (the sources were given so), else as display()
    stamp: Path | None = None             # touched after every successful build (make has no restat)
    config_file: Path | None = None       # a prerequisite in OUT/manifest.json.d
    rules: FileRules | None = None        # the config's per-file rules ([files])
    stage: ShaderStage | None = None      # --stage: of files named one by one
    output_names: str = "keep"            # keep: x.comp.glsl.spv; strip-glsl: x.comp.spv
    report_size: bool = False             # also compile with the profile's defaults, for bytes_saved
    notes: list[str] = dataclasses.field(default_factory=list)   # warnings from reading the config

    def dep_path(self, path: Path | str, output: bool = False) -> str:
        """A path as a depfile names it: as its input was given (the sources,
        or for an ``output`` the output folder), absolute or relative to
        the working folder."""
        absolute = self.out_dir.is_absolute() if output else self.depfile_absolute
        return os.path.abspath(path) if absolute else display(path)


@dataclasses.dataclass
class ShaderReport:
    job: ShaderJob
    status: str                 # compiled | cached | failed | skipped (--fail-fast stopped before it)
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


def displayed(d: Diagnostic) -> Diagnostic:
    """``d`` with its file and included-from chain as the user types them."""
    def link(text: str) -> str:
        path, sep, num = text.rpartition(":")
        return display(path) + sep + num if sep and num.isdigit() else display(text)

    return dataclasses.replace(d, file=display(d.file) if d.file else d.file, chain=[link(c) for c in d.chain],
                               message=display_text(d.message))


def _diag_json(d: Diagnostic) -> dict[str, Any]:
    return displayed(d).to_json()


@dataclasses.dataclass
class BuildReport:
    shaders: list[ShaderReport]
    seconds: float
    removed: list[str]
    warnings: list[str]
    check_changes: list[str]      # --check: outputs (and the manifest) that would change, removals apart
    manifest_changed: bool
    check: bool = False
    identical: list[list[str]] = dataclasses.field(default_factory=list)   # outputs with the same SPIR-V
    same_as: dict[str, str] = dataclasses.field(default_factory=dict)      # --scene: output -> the one written (displayed)
    out_dir: Path | None = None   # removed and check_changes are relative to it

    def output_shown(self, rel: str) -> str:
        """An output named relative to OUT (removed, check_changes) as the user types it."""
        return display(self.out_dir / rel) if self.out_dir is not None else rel

    def count(self, status: str) -> int:
        return sum(1 for s in self.shaders if s.status == status)

    @property
    def failed(self) -> int:
        return self.count("failed")

    @property
    def return_code(self) -> int:
        """0 ok; 1 a shader failed, or (--check) an output would change or be
        removed; with --check a shader that failed to compile is 3, so a
        script tells the two apart without --json."""
        if self.failed:
            return 3 if self.check else 1
        if self.check and (self.check_changes or self.removed):
            return 1
        return 0

    @property
    def shader_warnings(self) -> int:
        """Warning diagnostics over every shader (compiled or replayed from the cache)."""
        return sum(1 for s in self.shaders for d in s.diagnostics if d.severity == "warning")

    @property
    def bytes(self) -> int:
        return sum(s.size for s in self.shaders if s.status in ("compiled", "cached"))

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
                            "failed": self.failed, "skipped": self.count("skipped"), "seconds": round(self.seconds, 6),
                            "bytes": self.bytes, "bytes_saved": self.bytes_saved,
                            "removed": self.removed,
                            "identical_variants": self.identical,
                            "would_change": self.check_changes, "warnings": self.warnings,
                            "shader_warnings": self.shader_warnings}}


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
                                settings.remote_read_only or settings.check)
        except RemoteError as e:
            from ..cache.remote import redact

            compiler.warnings.append(f"remote cache {redact(settings.remote)} unusable ({e}); building locally")
    cached = CachedShaderCompiler(compiler, settings.cache_dir, settings.options.project_dir, remote, memory=memory)
    if settings.check:      # --check writes nothing: no entry, no LRU touch, no stats.log line
        cached.disk.writable = False
    return cached


def plan_jobs(settings: BuildSettings, notes: list[str] | None = None) -> list[ShaderJob]:
    """Every job of a full build of ``settings`` (scene, or tree + permutations);
    ``notes`` gets a warning per folder symlink left out."""
    if settings.scene is not None:
        jobs = scene_jobs(settings.scene, settings.rules, settings.output_names == "strip-glsl")
    else:
        excluded = [settings.out_dir.resolve(), settings.cache_dir.resolve()]
        links: list[tuple[str, str]] = []
        jobs = expand_permutations(discover(settings.sources, excluded, settings.rules, settings.stage,
                                            settings.output_names == "strip-glsl", links),
                                   settings.permutations)
        if notes is not None:
            notes += [_left_out(p, kind) for p, kind in links]
    first: dict[str, ShaderJob] = {}
    for j in jobs:
        other = first.setdefault(j.output_rel, j)
        if other is not j:
            from ..errors import UsageError

            raise UsageError(f"{display(other.source)} and {display(j.source)} would both be written to "
                             f"{display(settings.out_dir / j.output_rel)}",
                             hint="build them into different output folders (-o), or rename one")
    return jobs


def _left_out(path: str, kind: str) -> str:
    """The warning for an entry named like a shader (or a folder symlink) that the walk left out."""
    if kind == "link":
        return f"{display(path)}: a symlink to a folder, not followed (name its target as a SRC to build it)"
    if kind == "folder":
        return f"{display(path)}: a folder named like a shader; searched for shaders, not built"
    try:
        target = os.readlink(path)
    except OSError:
        target = "?"
    return f"{display(path)}: a symlink to {target}, which does not exist; not built"


def empty_warning(settings: BuildSettings, src: Path) -> str:
    """The warning for a source folder where no shader was found; where it
    holds stage-less ``.glsl`` files (a tree like FSR2's), how to give them one."""
    n = stageless_files(src.resolve(), [settings.out_dir, settings.cache_dir]) if src.is_dir() else 0
    if not n:
        return f"{display(src)}: no shaders found; nothing built or removed there"
    # a rule as the config in use spells it, its glob relative to that file's folder (where rules match)
    config = settings.config_file or settings.options.project_dir / "himalaya-shaderc.toml"
    table = "[tool.himalaya-shaderc.files]" if config.name == "pyproject.toml" else "[files]"
    glob = Path(os.path.relpath(src.resolve(), config.resolve().parent)).as_posix() + "/*.glsl"
    where = display(config) + ("" if settings.config_file else " (a new file)")
    return (f"{display(src)}: none of its {n} .glsl files has a shader stage, so nothing was built or removed "
            "there; name them <name>.<stage>.glsl, or give their stage in a rule of the config, e.g. "
            f'in {where}, {table} "{glob}" = {{ stage = "comp" }}')


def run_build(settings: BuildSettings, cached: CachedShaderCompiler | None = None,
              progress: Callable[[ShaderReport, int, int], None] | None = None,
              jobs_override: list[ShaderJob] | None = None,
              universe: list[ShaderJob] | None = None) -> BuildReport:
    """Build every shader of ``settings`` (or only ``jobs_override``). With
    ``universe`` (every job that exists now) the build is partial: outputs
    of universe jobs not rebuilt here keep their manifest entries, and only
    outputs of jobs outside the universe are removed. Per-shader failures
    go into the report; only environment problems raise."""
    start = time.perf_counter()
    out_dir = settings.out_dir.resolve()
    notes: list[str] = []
    jobs = jobs_override if jobs_override is not None else plan_jobs(settings, notes)
    cached = cached or make_compiler(settings)
    cached.new_run()
    if not settings.check:
        try:
            out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            file = next((p for p in [out_dir, *out_dir.parents] if p.exists() and not p.is_dir()), None)
            why = e.strerror if file is None else (
                "it is a file" if file == out_dir else f"{display(file)} is a file")
            raise EnvironmentError_(f"cannot create output folder {display(settings.out_dir)}: {why}",
                                    hint="choose a writable folder with -o") from e
        if not os.access(out_dir, os.W_OK):
            raise EnvironmentError_(f"output folder {display(out_dir)} is not writable",
                                    hint="fix its permissions or choose another with -o")
    stop = False
    o = settings.options
    baseline = None
    # --report-size: each shader is also built with the profile's default
    # flags (through the cache), to measure what --strip/--optimize saved
    if settings.report_size and (
            (o.optimize is not None and o.optimize != dataclasses.replace(o, optimize=None).effective_optimize)
            or (o.strip is not None and o.strip != dataclasses.replace(o, strip=None).effective_strip)):
        baseline = dataclasses.replace(o, optimize=None, strip=None)

    def options_of(job: ShaderJob) -> CompileOptions | None:
        opts = job_options(settings.options, job)
        return None if opts is settings.options else opts

    def finish(i: int, result: CompileResult) -> ShaderReport:
        """A compiled or cached result into its output (and depfile); runs
        in a compile worker for a miss."""
        job = jobs[i]
        output = out_dir / job.output_rel
        if settings.werror and result.ok and any(d.severity == "warning" for d in result.diagnostics):
            result = dataclasses.replace(result, spirv=b"", diagnostics=[
                dataclasses.replace(d, severity="error", message=d.message + " (--Werror)")
                if d.severity == "warning" else d for d in result.diagnostics])
        status = "failed" if not result.ok else ("cached" if result.cached else "compiled")
        report = ShaderReport(job, status, result.seconds, result.diagnostics, output, includes=result.includes,
                              probes=result.probes, size=len(result.spirv), key=result.key)
        if result.ok and baseline is not None:
            base_opts = options_of(job) or o
            base_opts = dataclasses.replace(base_opts, optimize=None, strip=None)
            b = cached.compile_from_file(job.source, job.stage, root=job.root, options=base_opts)
            if b.ok:
                report.baseline_size = len(b.spirv)
        if not result.ok:
            return report
        dep_data = None
        if settings.depfile:
            deps = [settings.dep_path(job.source)] + [settings.dep_path(i) for i in result.includes]
            try:
                dep_data = depfile_text(settings.dep_path(output, output=True), deps).encode()
            except ValueError as e:
                report.diagnostics = report.diagnostics + [Diagnostic(str(job.source), None, "warning",
                                                                      f"depfile not written: {e}")]
        if settings.check:
            report.changed = needs_write(output, result.spirv)
            report._dep_changed = dep_data is not None and needs_write(  # type: ignore[attr-defined]
                Path(str(output) + ".d"), dep_data)
        else:
            try:
                report.changed = write_if_changed(output, result.spirv)
                if dep_data is not None:
                    write_if_changed(Path(str(output) + ".d"), dep_data)
                    report._dep_digest = file_digest(dep_data)  # type: ignore[attr-defined]
            except OSError as e:
                report.status = "failed"
                report.diagnostics.append(Diagnostic(str(output), None, "error",
                                                     f"cannot write output: {e.strerror}"))
        # the manifest needs only the digest: holding 10,000 modules until the end cost ~100 MB
        report._digest = (file_digest(result.spirv), len(result.spirv))  # type: ignore[attr-defined]
        return report

    def stopped(job: ShaderJob) -> ShaderReport:
        """A shader not attempted: --fail-fast stopped the build (not a failure of its own)."""
        return ShaderReport(job, "skipped", 0.0, [], out_dir / job.output_rel)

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

    finished = 0

    def done(i: int, r: ShaderReport) -> None:
        nonlocal stop, finished
        reports[i] = r
        if r.status == "failed" and not settings.keep_going:
            stop = True
        finished += 1
        if progress:
            progress(r, finished, len(jobs))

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
    # --scene maps identical variants to one output: last time's mapping
    prior = read_manifest(out_dir)["outputs"] if settings.scene is not None else {}
    for i, job in enumerate(jobs):
        if stop:
            done(i, stopped(job))
            continue
        output = out_dir / job.output_rel
        if prior.get(job.output_rel, {}).get("same_as"):
            output = out_dir / prior[job.output_rel]["same_as"]   # mapped to that output last time
        if index is not None:
            e = index.lookup(job, output, settings.depfile, cached._stat)
            if e is not None and not (settings.werror and e.get("diag")):
                incs, probes = index.includes(e)
                r = ShaderReport(job, "cached", 0.0, index.diagnostics(e), output, includes=incs, probes=probes,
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
    mapped = [rel for rel in same_as if (out_dir / rel).exists()]    # written before the mapping

    # 3. The manifest: this build's entries merged into the one on disk,
    #    under a lock, so builds into one folder keep each other's entries.
    every = universe if universe is not None else jobs
    scope, empty = _scope(settings, every)
    warnings_extra = settings.notes + notes + [empty_warning(settings, s) for s in empty]
    if settings.stage is not None and settings.scene is None:
        warnings_extra += [f"--stage {settings.stage.value} applies only to shader files named on the command "
                           f"line, not to the folder {display(s)}; give a folder's files a stage with a [files] "
                           "rule in the config" for s in settings.sources if s.is_dir()]
    produced = {j.output_rel for j in every}
    rels_of: dict[str, set[str]] = {}
    for j in every:
        rels_of.setdefault(str(j.source), set()).add(j.rel)
    manifest_path = out_dir / MANIFEST
    with _manifest_lock(out_dir, settings.check):
        old_manifest = read_manifest(out_dir)["outputs"]
        new_manifest = {rel: entry for rel, entry in old_manifest.items()
                        if rel in produced or not _stale(cached, rel, entry, scope, rels_of, settings.scene)}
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
                if r.job.target_env:
                    new_manifest[rel]["target_env"] = r.job.target_env
            # a failed shader keeps its last good output and its entry (kept above)
        removed = remove_stale(out_dir, old_manifest, set(new_manifest), settings.check)
        mbytes = manifest_bytes(new_manifest)
        manifest_changed = needs_write(manifest_path, mbytes)
        mapped = [rel for rel in same_as if (out_dir / rel).exists()]    # written before the mapping
        check_changes: list[str] = []
        if settings.check:
            check_changes = sorted([r.job.output_rel for r in reports if r.changed] + mapped
                                   + [r.job.output_rel + ".d" for r in reports if getattr(r, "_dep_changed", False)]
                                   + ([MANIFEST] if manifest_changed else []))
        elif manifest_changed:
            try:
                write_if_changed(manifest_path, mbytes)
            except OSError as e:
                raise EnvironmentError_(f"cannot write {display(manifest_path)}: {e.strerror} (outputs written so "
                                        "far are complete; the next build rewrites the manifest)",
                                        hint="free disk space or choose another output folder with -o") from e
    if settings.depfile and jobs_override is None:
        tree = _tree_depfile(settings, jobs, reports, manifest_path, warnings_extra)
        tree_path = Path(str(manifest_path) + ".d")
        if tree is not None and settings.check:
            if needs_write(tree_path, tree):
                check_changes = sorted(check_changes + [MANIFEST + ".d"])
        elif tree is not None:
            write_if_changed(tree_path, tree)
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
                    [str(p) for p in r.includes], [str(p) for p in r.probes], getattr(r, "_dep_digest", None),
                    r.diagnostics)
                   for r in reports if r.status != "failed" and r.key and getattr(r, "_digest", None)
                   and not (settings.depfile and getattr(r, "_dep_digest", None) is None)]
        slow = any(not getattr(r, "_fast", False) for r in reports if r.status != "failed")
        if slow or touch or index.dirty_outputs or manifest_changed or set(index.jobs) != {rec[0].output_rel for rec in records}:
            index.write(run_start_ns, records, touch)
    warnings = list(dict.fromkeys(warnings_extra + cached.warnings))
    if groups and cached.disk.writable:
        from .identical import share_blobs

        share_blobs(cached.disk.dir, groups)
    _after_build(settings, cached, reports, time.perf_counter() - start, warnings)
    identical = [[display(out_dir / r.job.output_rel) for r in g] for g in groups]
    report = BuildReport(reports, time.perf_counter() - start, removed, warnings, check_changes, manifest_changed,
                         settings.check, identical,
                         {display(out_dir / a): display(out_dir / b) for a, b in same_as.items()}, out_dir)
    if settings.stamp is not None and not settings.check and report.return_code == 0:
        try:
            settings.stamp.parent.mkdir(parents=True, exist_ok=True)
            settings.stamp.touch()
        except OSError as e:
            raise EnvironmentError_(f"cannot touch the stamp {display(settings.stamp)}: {e.strerror}",
                                    hint="choose a writable path with --stamp") from e
    return report


def _tree_depfile(settings: BuildSettings, jobs: list[ShaderJob], reports: list[ShaderReport],
                  manifest_path: Path, warnings: list[str]) -> bytes | None:
    """The text of ``OUT/manifest.json.d``: one make/ninja rule for the
    whole tree (None, with a warning, when a path cannot be written in it)."""
    includes = [i for r in reports for i in r.includes]
    probes = [p for r in reports for p in r.probes]
    extra = [p for p in (settings.config_file, settings.scene) if p is not None]
    extra += [s for s in settings.sources if s.is_dir()]
    deps = tree_deps([(j.source, j.root) for j in jobs], includes, probes, [Path(os.path.abspath(p)) for p in extra])
    # the stamp first: ninja wants the depfile to name the edge's first output
    targets = ([str(settings.stamp)] if settings.stamp else []) + [settings.dep_path(manifest_path, output=True)]
    try:
        text = depfile_text(targets, [settings.dep_path(d) for d in deps])
    except ValueError as e:
        warnings.append(f"{display(manifest_path)}.d not written: {e}")
        return None
    return text.encode()


def _scope(settings: BuildSettings, jobs: list[ShaderJob]) -> tuple[list[str], list[Path]]:
    """The folders whose outputs this build owns (as ``/``-terminated real
    paths): the scene's folder, or each SRC folder in which it found a
    shader. Named files own nothing but their own outputs. Also the SRC
    folders with no shader at all (a warning; they own nothing)."""
    if settings.scene is not None:
        return [str(settings.scene.resolve().parent).rstrip("/") + "/"], []
    found = [str(j.source) for j in jobs]
    scope, empty = [], []
    for s in settings.sources:
        if not s.is_dir():
            continue
        prefix = str(s.resolve()).rstrip("/") + "/"
        if any(f.startswith(prefix) for f in found):
            scope.append(prefix)
        else:
            empty.append(s)
    return scope, empty


def _stale(cached: CachedShaderCompiler, rel: str, entry: Any, scope: list[str], rels_of: dict[str, set[str]],
           scene: Path | None) -> bool:
    """Whether an earlier manifest entry that this build does not produce
    goes: its source lies in the build's scope and is gone (or, for a
    scene, is not selected), or it is a variant of a source built now that
    this build no longer makes (a permutation dropped). A source built now
    under another root (a subfolder named on its own) keeps its output."""
    source = entry.get("source") if isinstance(entry, dict) else None
    if not isinstance(source, str):
        return False
    path = str(cached.abs(source))
    if not any(path.startswith(prefix) for prefix in scope):
        return False
    if scene is not None:
        return True
    rels = rels_of.get(path)
    return not rels or any(rel.startswith(r + ".") for r in rels)


class _manifest_lock:
    """An exclusive lock on ``OUT/.manifest.lock`` (flock) while a build
    merges its entries into the manifest; none for --check, which writes nothing."""

    def __init__(self, out_dir: Path, check: bool) -> None:
        self.path = None if check else out_dir / ".manifest.lock"
        self.fd: int | None = None

    def __enter__(self) -> None:
        if self.path is None:
            return
        import fcntl

        try:
            self.fd = os.open(self.path, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
            fcntl.flock(self.fd, fcntl.LOCK_EX)
        except OSError as e:
            raise EnvironmentError_(f"cannot lock {display(self.path)}: {e.strerror}",
                                    hint="fix the output folder's permissions or choose another with -o") from e

    def __exit__(self, *exc: Any) -> None:
        if self.fd is not None:
            os.close(self.fd)      # closing releases the lock
            self.fd = None


def _fingerprint(settings: BuildSettings, cached: CachedShaderCompiler) -> str:
    """Everything besides the files that decides a build's outputs."""
    from .. import __version__

    o = settings.options
    return fingerprint({"version": __version__, "identity": cached.compiler.identity, **o.flags(),
                        "project": str(cached.project_dir),
                        "rules": settings.rules.fingerprint() if settings.rules else None,
                        "stage": settings.stage, "output_names": settings.output_names,
                        "depfile": [settings.depfile, settings.depfile_absolute, settings.out_dir.is_absolute(),
                                    _cwd() if settings.depfile else None]})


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
            n = got["removed"]
            warnings.append(f"{display(disk.dir)}: the cache held {manage.human_size(size)}, over max_size "
                            f"{manage.human_size(settings.max_size)}; evicted {n} least recently used "
                            f"entr{'y' if n == 1 else 'ies'}")
