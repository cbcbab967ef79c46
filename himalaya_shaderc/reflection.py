"""``reflect``: what each shader variant of a build needs, as one versioned
JSON document (schema in docs/reflect.md).

Every variant is compiled twice through the build cache: with the build's
own options (the module an engine loads; its resources are the statically
used ones, since the optimiser drops the rest) and binding-preserving, the
debug profile (unoptimised, names kept; it declares every resource of the
source). Both reflections come from ``spirv-cross --reflect``: the used one
through pipelines/reflect.py's Reflector (shared with ``pipelines``), the
declared one from spirv-cross's JSON, memoised on disk by the module's BLAKE3
digest like the Reflector's. pipelines/shader_entry.py turns the two into
one variant's entry.
"""
from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any


from .builder.index import BuildIndex, fingerprint
from .builder.plan import ShaderJob, job_options
from .variant import define_key
from .builder.runner import BuildSettings, display, index_fingerprint, make_compiler, plan_jobs
from .cache.compiler import CachedShaderCompiler
from .cache.files import atomic_write, content_digest, file_digest
from .cache.layout import CacheLayout
from .compile.types import CompileOptions
from .errors import EXIT_FAILED, EXIT_OK, EnvironmentError_
from .pipelines import enums
from .pipelines.reflect import Reflection, Reflector
from .pipelines.shader_entry import shader_entry

FORMAT = 1
CROSS_FORMAT = 1   # the memo of spirv-cross's JSON under <cache>/reflect/
ENTRY_FORMAT = 3   # a variant's entry under <cache>/reflect/entries/


@dataclasses.dataclass
class ReflectReport:
    shaders: list[dict[str, Any]]
    errors: list[dict[str, Any]]
    warnings: list[str]

    @property
    def return_code(self) -> int:
        return EXIT_FAILED if self.errors else EXIT_OK

    def to_json(self) -> dict[str, Any]:
        return {"format": FORMAT, "shaders": self.shaders, "errors": self.errors}


def declared_options(options: CompileOptions) -> CompileOptions:
    """The binding-preserving compile: unoptimised, names kept."""
    return dataclasses.replace(options, profile="debug", optimize=None, strip=None)


class ShaderReflector:
    """Reflects compiled variants; one per run, shared by its threads."""

    def __init__(self, cached: CachedShaderCompiler, cache_dir: Path) -> None:
        self.cached = cached
        self.reflector = Reflector(cache_dir)
        self.dir = CacheLayout(cache_dir).reflect
        self.exe = self.reflector.exe
        self.compiled: dict[tuple[Any, ...], Any] = {}      # compile_all's results, by call

    def compile_all(self, variants: list[tuple[ShaderJob, CompileOptions]], jobs: int) -> None:
        """Compile both modules of every variant through the cache, the
        misses in the crash-isolating pool (a compiler that crashes fails
        only its variant); ``core`` then takes them from here."""
        from .builder.workers import compile_each

        calls = list(dict.fromkeys(c for job, options in variants for c in _calls(job, options)))
        self.compiled.update(zip(calls, compile_each(self.cached, calls, jobs)))

    def compile(self, job: ShaderJob, options: CompileOptions) -> Any:
        """One module of a variant: compile_all's, else compiled here."""
        call = (job.source, job.stage, job.root, options)
        found = self.compiled.get(call)
        return found if found is not None else self.cached.compile_from_file(
            job.source, job.stage, root=job.root, options=options)

    def cross_json(self, spirv: bytes) -> dict[str, Any]:
        """spirv-cross's own reflection of ``spirv``, memoised on disk."""
        digest = content_digest(spirv)
        path = self.dir / f"{digest}.cross.json"
        try:
            d = json.loads(path.read_bytes())
            if isinstance(d, dict) and d.get("format") == CROSS_FORMAT:
                return d["cross"]
        except (OSError, ValueError, KeyError):
            pass
        if self.exe is None:
            raise EnvironmentError_("spirv-cross not found on PATH",
                                    hint="install it: apt-get install spirv-cross (scripts/setup.sh does)")
        proc = subprocess.run([self.exe, "-", "--reflect"], input=spirv, capture_output=True, timeout=60)
        if proc.returncode != 0:
            raise EnvironmentError_(f"spirv-cross --reflect failed: {proc.stderr.decode(errors='replace').strip()}")
        data = json.loads(proc.stdout)
        try:
            atomic_write(path, json.dumps({"format": CROSS_FORMAT, "cross": data}).encode(),
                         inside=self.dir.parent)     # never through a link planted in a shared cache
        except OSError:
            pass
        return data

    def used(self, spirv: bytes, options: CompileOptions) -> Reflection:
        """The Reflector's reflection of the built module, with the same
        helpers ``pipelines`` passes (their results are memoised by digest,
        so they must be the same)."""
        tools = self.cached.compiler.tools
        env = options.target_env

        def used(module: bytes) -> bytes:
            if options.effective_optimize != "none":
                return module
            return tools.optimize(module, env, "performance")[0] or module

        def scalar_only(module: bytes) -> bool:
            return tools.validate_layout(module, env, scalar=False) is not None

        return self.reflector.reflect(spirv, scalar_only, used)

    def variant(self, job: ShaderJob, options: CompileOptions, output: str) -> dict[str, Any]:
        """One variant's entry of the document; raises _Failed with the
        diagnostics of a compile that failed."""
        return with_job(self.core(job, options)[0], job, output)

    def core(self, job: ShaderJob, options: CompileOptions) -> tuple[dict[str, Any], Any, Any]:
        """(the entry without the job's own fields, the built result, the
        binding-preserving result); raises _Failed for a failed compile."""
        built = self.compile(job, options)
        if not built.ok:
            raise _Failed(built.diagnostics)
        declared = built
        dopts = declared_options(options)
        if dopts != options:
            declared = self.compile(job, dopts)
            if not declared.ok:
                raise _Failed(declared.diagnostics)
        used = self.used(built.spirv, options)
        core = shader_entry(self.cross_json(declared.spirv), used, built.spirv, job.stage.value, declared.spirv)
        return core, built, declared


def _calls(job: ShaderJob, options: CompileOptions) -> list[tuple[Any, ...]]:
    """The compiles of one variant's reflection: built, then binding-preserving."""
    dopts = declared_options(options)
    return [(job.source, job.stage, job.root, o) for o in ([options] if dopts == options else [options, dopts])]


def with_job(core: dict[str, Any], job: ShaderJob, output: str) -> dict[str, Any]:
    """The document's entry: the job's own fields, then the reflection."""
    return {"source": display(job.source), "stage": enums.STAGE_OF_EXT[job.stage.value],
            "defines": {n: v for n, v in job.defines}, "output": output, **core}


class _Failed(Exception):
    def __init__(self, diagnostics: list[Any]) -> None:
        self.diagnostics = diagnostics


def reflect_build(settings: BuildSettings) -> ReflectReport:
    """Reflect every variant ``settings`` would build. Per-shader failures
    go into the report; a missing spirv-cross raises.

    Like a no-op build, a warm run costs a stat per file: each variant's
    entry is kept in ``<cache>/reflect/entries/`` and the build index
    (builder/index.py, keyed by that folder) serves it while its source,
    includes and probes keep their recorded stats. Anything else goes
    through the build cache."""
    jobs = plan_jobs(settings)
    cached = make_compiler(settings)
    cached.new_run()
    refl = ShaderReflector(cached, settings.cache_dir)
    out_dir = settings.out_dir
    fp = fingerprint({"build": index_fingerprint(settings, cached), "format": FORMAT, "entry": ENTRY_FORMAT,
                      "spirv-cross": _exe_sig(refl.exe)})
    # the cache folder is resolved, its insides never: a link planted inside it is not followed
    entries = CacheLayout(settings.cache_dir.resolve()).reflect / "entries" / fp[:16]
    index = BuildIndex.load(settings.cache_dir.resolve(), entries, fp)
    run_start_ns = time.time_ns()
    results: list[tuple[dict[str, Any] | None, dict[str, Any] | None]] = [(None, None)] * len(jobs)
    spirv: dict[int, str] = {}          # job index -> digest of its built SPIR-V
    records: list[tuple[Any, ...]] = []
    misses = _serve(jobs, index, entries, cached, out_dir, results, spirv, records)
    if misses:
        refl.compile_all([(jobs[i], job_options(settings.options, jobs[i])) for i in misses], settings.jobs)

        def one(i: int) -> _Reflected:
            return _reflect_miss(refl, settings, jobs[i], entries, out_dir)

        with ThreadPoolExecutor(max_workers=max(1, min(settings.jobs, len(misses)))) as pool:
            for i, (entry, error, record, digest) in zip(misses, pool.map(one, misses)):
                results[i] = (entry, error)
                if digest is not None:
                    spirv[i] = digest
                if record is not None:
                    records.append(record)
    if misses or index.dirty_outputs or set(index.jobs) != {r[0].output_rel for r in records}:
        index.write(run_start_ns, records, False)
    if settings.scene is not None:
        # `build --scene` writes one output per group of identical variants (manifest `same_as`)
        from .builder.identical import identical_groups

        for g in identical_groups(sorted(spirv), digest=spirv.get, job=jobs.__getitem__):
            for i in g[1:]:
                results[i][0]["output"] = display(out_dir / jobs[g[0]].output_rel)   # type: ignore[index]
    order = lambda d: (d["source"], sorted(d["defines"].items(), key=define_key))  # noqa: E731
    shaders = sorted((s for s, _ in results if s is not None), key=order)
    errors = sorted((e for _, e in results if e is not None), key=order)
    return ReflectReport(shaders, errors, list(dict.fromkeys(cached.warnings)))


# (entry, error, index record, digest of the built SPIR-V) of one variant
_Reflected = tuple[dict[str, Any] | None, dict[str, Any] | None, tuple[Any, ...] | None, str | None]


def _serve(jobs: list[ShaderJob], index: BuildIndex, entries: Path, cached: CachedShaderCompiler, out_dir: Path,
           results: list[tuple[dict[str, Any] | None, dict[str, Any] | None]], spirv: dict[int, str],
           records: list[tuple[Any, ...]]) -> list[int]:
    """Fill ``results``, ``spirv`` and ``records`` with the entries the build
    index serves; returns the indices of the jobs it does not."""
    misses: list[int] = []
    for i, job in enumerate(jobs):
        path = entries / (job.output_rel + ".json")
        e = index.lookup(job, path, False, cached._stat)
        if e is not None:
            try:
                stored = json.loads(path.read_bytes())
                core, spirv[i] = stored["entry"], stored["spirv"]
            except (OSError, ValueError, KeyError, TypeError):
                misses.append(i)
                continue
            results[i] = (with_job(core, job, display(out_dir / job.output_rel)), None)
            incs, probes = index.includes(e)
            records.append((job, path, e["key"], e["xxh3"], e["size"], [str(p) for p in incs],
                            [str(p) for p in probes], None, []))
        else:
            misses.append(i)
    return misses


def _reflect_miss(refl: ShaderReflector, settings: BuildSettings, job: ShaderJob, entries: Path,
                  out_dir: Path) -> _Reflected:
    """Reflect one variant through the build cache and keep its entry
    under ``entries`` for the index."""
    opts = job_options(settings.options, job)
    try:
        core, built, declared = refl.core(job, opts)
    except _Failed as e:
        diags = [d.to_json() for d in e.diagnostics]
        for d in diags:
            if d.get("file"):
                d["file"] = display(d["file"])
        return None, {"source": display(job.source), "defines": {n: v for n, v in job.defines},
                      "diagnostics": diags or [{"message": "failed"}]}, None, None
    digest = file_digest(built.spirv)
    data = json.dumps({"spirv": digest, "entry": core}, separators=(",", ":")).encode()
    path = entries / (job.output_rel + ".json")
    record: tuple[Any, ...] | None = None
    try:
        atomic_write(path, data, inside=settings.cache_dir.resolve())
        incs = list(dict.fromkeys(str(p) for p in built.includes + declared.includes))
        probes = list(dict.fromkeys(str(p) for p in built.probes + declared.probes))
        record = (job, path, built.key, file_digest(data), len(data), incs, probes, None, [])
    except OSError:
        pass     # a read-only cache: the next run goes through the build cache again
    return with_job(core, job, display(out_dir / job.output_rel)), None, record, digest


def _exe_sig(exe: str | None) -> list[Any]:
    """Which spirv-cross: its path and stat (a new version reflects afresh)."""
    if exe is None:
        return [None]
    try:
        st = os.stat(exe)
        return [exe, st.st_size, st.st_mtime_ns]
    except OSError:
        return [exe]


def write_document(path: Path, doc: dict[str, Any]) -> None:
    """``doc`` to ``path`` atomically."""
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(path, (json.dumps(doc, indent=1) + "\n").encode())
