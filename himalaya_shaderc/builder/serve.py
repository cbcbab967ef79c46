"""Phase 1 of a build, serve: each shader from the build index (a stat per
file, nothing read), else from the content-hash cache; what neither holds
goes to the compile workers as soon as it is found."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from ..cache.compiler import CachedShaderCompiler, Prepared
from ..paths import cwd_real
from .index import BuildIndex, fingerprint
from .outcome import Outcomes, ShaderOutcome
from .outputs import read_manifest
from .plan import ShaderJob
from .produce import OutputWriter
from .report import ShaderReport, ShaderStatus
from .settings import BuildSettings
from .workers import MissCompiler


def index_fingerprint(settings: BuildSettings, cached: CachedShaderCompiler) -> str:
    """Everything besides the files that decides a build's outputs."""
    from .. import __version__

    o = settings.options
    return fingerprint({"version": __version__, "identity": cached.compiler.identity, **o.flags(),
                        "project": str(cached.project_dir),
                        "rules": settings.rules.fingerprint() if settings.rules else None,
                        "stage": settings.stage, "output_names": settings.output_names,
                        "depfile": [settings.depfile, settings.depfile_absolute, settings.out_dir.is_absolute(),
                                    cwd_real() if settings.depfile else None]})


def open_index(writer: OutputWriter, full: bool) -> BuildIndex | None:
    """The build index of the output folder, for a ``full`` build (not the
    partial builds of watch) that reads the disk tier only; None with
    --report-size, whose every shader is also built with other flags."""
    cached = writer.cached
    if not full or cached.use_memory or writer.baseline is not None:
        return None
    return BuildIndex.load(cached.disk.dir.resolve(), writer.out_dir, index_fingerprint(writer.settings, cached))


def serve(writer: OutputWriter, outcomes: Outcomes, misses: MissCompiler, index: BuildIndex | None) -> list[str]:
    """Serve every job it can, in job order, into ``outcomes``; hand the
    misses to ``misses``. Returns the cache keys the index served (their
    entries' LRU clock)."""
    settings, out_dir = writer.settings, writer.out_dir
    served: list[str] = []
    # --scene maps identical variants to one output: last time's mapping
    prior: dict[str, Any] = read_manifest(out_dir)["outputs"] if settings.scene is not None else {}
    for i, job in enumerate(outcomes.jobs):
        if outcomes.stop:
            outcomes.done(i, ShaderOutcome.skipped(job, out_dir))
            continue
        if index is not None:
            hit = _from_index(index, writer, job, _output_of(job, out_dir, prior))
            if hit is not None:
                if hit.key:
                    served.append(hit.key)
                outcomes.done(i, hit)
                continue
        if misses.takes_unlooked:
            misses.add(i, None)         # the workers look it up in parallel
            continue
        found = writer.lookup(job)
        if isinstance(found, Prepared):
            misses.add(i, found)
        elif writer.baseline is not None and found.ok:
            writer.measured.append((i, found))     # its baseline is compiled in the workers: compile_misses
        else:
            outcomes.done(i, writer.finish(job, found))
    return served


def _output_of(job: ShaderJob, out_dir: Path, prior: dict[str, Any]) -> Path:
    """Where the job's output is: its own, or the output a --scene build
    mapped it to last time (an identical variant)."""
    entry = prior.get(job.output_rel)
    same_as = entry.get("same_as") if isinstance(entry, dict) else None
    return out_dir / (same_as if isinstance(same_as, str) and same_as else job.output_rel)


def _from_index(index: BuildIndex, writer: OutputWriter, job: ShaderJob, output: Path) -> ShaderOutcome | None:
    """The job's outcome as the index recorded it, when nothing it depends
    on changed (with --Werror, a shader with warnings is compiled again)."""
    settings = writer.settings
    e = index.lookup(job, output, settings.depfile, writer.cached._stat)
    if e is None or (settings.werror and e.get("diag")):
        return None
    incs, probes = index.includes(e)
    report = ShaderReport(job, ShaderStatus.CACHED, 0.0, index.diagnostics(e), output, includes=incs,
                          probes=probes, size=e["size"], key=e["key"], from_index=True)
    dep = e.get("dep")
    return ShaderOutcome(report, digest=(e["xxh3"], e["size"]), dep_digest=dep[1] if dep is not None else None)
