"""Run a build, in four phases over one ShaderOutcome per shader:

    serve      serve.py      from the build index, else the content-hash cache
    compile    produce.py    the misses on the workers; each output written
    reconcile  reconcile.py  the manifest, stale outputs, the tree depfile
    record     record.py     the build index, shared blobs, cache log, stamp

The plan (which shaders) is plan.py's; what the build reports, report.py's.
Paths: every path a phase holds is an absolute Path (a job's source and
root, the output folder resolved once here); strings appear only in the
manifest and index records, and display() writes them for people."""
from __future__ import annotations

import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

from ..cache.compiler import CachedShaderCompiler
from ..compile import ShaderCompiler
from ..errors import BuildInterrupted, EnvironmentError_
from ..paths import display
from .forecast import forecast
from .journal import Journal
from .outcome import Outcomes, Progress, ShaderOutcome
from .plan import ShaderJob, empty_warning, plan_jobs
from .produce import OutputWriter, compile_misses, miss_compiler
from .reconcile import reconcile, refuse_taken_outputs
from .record import log_and_trim, record_index, share_identical, touch_stamp
from .report import BuildReport, ShaderReport, ShaderStatus, diag_json, displayed
from .serve import index_fingerprint, open_index, serve
from .settings import BuildSettings

if TYPE_CHECKING:      # the session's pool (socket, pickle) is imported only by a build that uses one
    from .session import SessionWorkers

# The names the rest of the package (watch, reflection, cli/) takes from here.
__all__ = ["BuildReport", "BuildSettings", "ShaderReport", "ShaderStatus", "diag_json", "display", "displayed",
           "empty_warning", "index_fingerprint", "make_compiler", "plan_jobs", "run_build"]


def make_compiler(settings: BuildSettings, long_lived: bool = False) -> CachedShaderCompiler:
    """The cached compiler of a build; ``long_lived`` (watch) keeps the
    memory tier, which a one-shot build never reads twice."""
    compiler = ShaderCompiler(settings.options, engine=settings.engine)
    remote = None
    if settings.remote:
        from ..cache.remote import RemoteError, open_remote
        from ..cache.remote_tier import RemoteTier, read_trust

        trust = read_trust(settings.remote_keys)
        try:
            remote = RemoteTier(open_remote(settings.remote, settings.remote_namespace, settings.remote_timeout),
                                settings.remote_read_only or settings.check, settings.remote_budget, trust)
        except RemoteError as e:
            from ..cache.remote import redact

            compiler.warnings.append(f"remote cache {redact(settings.remote)} unusable ({e}); building locally")
    cached = CachedShaderCompiler(compiler, settings.cache_dir, settings.options.project_dir, remote,
                                  memory=long_lived)
    if settings.check:      # --check writes nothing: no entry, no LRU touch, no stats.log line
        cached.disk.writable = False
    cached.disk.claim(make=not settings.check)     # a folder that is no cache of ours: exit 2, nothing written
    return cached


def run_build(settings: BuildSettings, cached: CachedShaderCompiler | None = None,
              progress: Progress | None = None, jobs_override: list[ShaderJob] | None = None,
              universe: list[ShaderJob] | None = None, session: SessionWorkers | None = None) -> BuildReport:
    """Build every shader of ``settings`` (or only ``jobs_override``). With
    ``universe`` (every job that exists now) the build is partial: outputs
    of universe jobs not rebuilt here keep their manifest entries, and only
    outputs of jobs outside the universe are removed. ``session``: the
    compile workers of a long-lived process (watch). Per-shader failures
    go into the report; only environment problems raise."""
    start = time.perf_counter()
    out_dir = settings.out_dir.resolve()
    notes: list[str] = []
    jobs = jobs_override if jobs_override is not None else plan_jobs(settings, notes)
    cached = cached or make_compiler(settings)
    cached.new_run()
    if settings.scene is None:      # a build may not take over another source's output
        refuse_taken_outputs(cached, out_dir, jobs)
    if not settings.check:
        _make_out_dir(settings, out_dir)
    writer = OutputWriter(settings, cached, out_dir)
    outcomes = Outcomes(jobs, settings.keep_going, progress)

    run_start_ns = time.time_ns()
    index = open_index(writer, full=jobs_override is None)
    misses = miss_compiler(writer, outcomes, session)
    try:
        served = serve(writer, outcomes, misses, index)
        compile_misses(misses, outcomes, out_dir, writer)
    except KeyboardInterrupt as e:
        finished = outcomes.all()
        _keep_finished(settings, cached, out_dir, finished, universe or jobs, time.perf_counter() - start,
                       writer.journal)
        # finished: the reported outputs, and those the journal shows a worker wrote before it was stopped
        kept = sum(1 for o in finished if o.ok) + len(writer.journal.adopted)
        raise BuildInterrupted(kept, len(jobs)) from e
    done = outcomes.all()

    every = universe if universe is not None else jobs
    rec = reconcile(settings, cached, out_dir, done, every, notes,
                    tree_depfile=settings.depfile and jobs_override is None,
                    previous=index.outputs() if index is not None else None, journal=writer.journal)

    if index is not None and not settings.check:
        record_index(index, settings, cached, done, served, run_start_ns, rec.manifest_changed)
    warnings = list(dict.fromkeys(rec.warnings + cached.warnings))
    share_identical(cached, rec.groups)
    logged = log_and_trim(settings, cached, done, time.perf_counter() - start, warnings)
    identical = [[display(out_dir / o.job.output_rel) for o in g] for g in rec.groups]
    report = BuildReport([o.report for o in done], time.perf_counter() - start, rec.removed, warnings,
                         rec.check_changes, rec.manifest_changed, settings.check, identical,
                         {display(out_dir / a): display(out_dir / b) for a, b in rec.same_as.items()}, out_dir)
    # a no-op replay loads no engine: only one whose identity is a library's
    # (the cli/noop.py record stats the package's paths) may be replayed,
    # not a glslangValidator program it never stats
    in_process = getattr(getattr(cached.compiler, "engine", None), "in_process", False)
    if index is not None and in_process:
        report.noop = forecast(index, writer, done, logged, warnings, rec.manifest_xxh3, rec.tree_depfile_xxh3)
    touch_stamp(settings, report)
    return report


def _keep_finished(settings: BuildSettings, cached: CachedShaderCompiler, out_dir: Path,
                   finished: list[ShaderOutcome], every: list[ShaderJob], seconds: float,
                   journal: Journal) -> None:
    """An interrupted build: list the outputs it finished in the manifest
    (as a partial build over ``every``), so that a source deleted before the
    next build still has its output removed, and log its cache counters.
    No build index or no-op record is written."""
    if settings.check:
        return
    if any(o.ok for o in finished):
        reconcile(settings, cached, out_dir, finished, every, [], tree_depfile=False, journal=journal)
    log_and_trim(settings, cached, finished, seconds, [], interrupted=True)


def _make_out_dir(settings: BuildSettings, out_dir: Path) -> None:
    """Create the output folder; raise EnvironmentError_ saying why it
    cannot be (a file in its place, or no permission)."""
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
