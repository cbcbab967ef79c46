"""Phase 2 of a build, compile: each shader's result (compiled, or found
in the cache) into its output file and depfile, and the build's cache
misses compiled on the workers (workers.py)."""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import TYPE_CHECKING

from ..cache.compiler import CachedShaderCompiler, Prepared
from ..cache.files import atomic_write, file_digest
from ..compile.types import CompileOptions, CompileResult, Diagnostic
from ..paths import depfile_of
from .journal import Journal
from .outcome import Outcomes, ShaderOutcome
from .outputs import depfile_text, needs_write, write_if_changed
from .plan import ShaderJob, job_options
from .reconcile import manifest_entry
from .report import ShaderReport, ShaderStatus
from .settings import BuildSettings
from .workers import MissCompiler

if TYPE_CHECKING:      # the session's pool (socket, pickle) is imported only by a build that uses one
    from .session import SessionWorkers


def baseline_options(settings: BuildSettings) -> CompileOptions | None:
    """--report-size: the options with the profile's default flags, to build
    each shader with as well and measure what --strip/--optimize saved;
    None when they change nothing."""
    o = settings.options
    if settings.report_size and (
            (o.optimize is not None and o.optimize != dataclasses.replace(o, optimize=None).effective_optimize)
            or (o.strip is not None and o.strip != dataclasses.replace(o, strip=None).effective_strip)):
        return dataclasses.replace(o, optimize=None, strip=None)
    return None


class OutputWriter:
    """Turns a shader's CompileResult into its output and its outcome; in a
    forked compile worker for a miss, so it holds nothing a worker's
    result must send back but the outcome."""

    def __init__(self, settings: BuildSettings, cached: CachedShaderCompiler, out_dir: Path) -> None:
        self.settings, self.cached, self.out_dir = settings, cached, out_dir
        self.baseline = baseline_options(settings)
        self.journal = Journal(out_dir)
        # --report-size: the cache hits whose baseline is compiled in the workers before they are finished
        self.measured: list[tuple[int, CompileResult]] = []

    def options_of(self, job: ShaderJob) -> CompileOptions | None:
        """The job's own options, or None where they are the build's."""
        opts = job_options(self.settings.options, job)
        return None if opts is self.settings.options else opts

    def lookup(self, job: ShaderJob) -> Prepared | CompileResult:
        """A job's cached result (or the result of a source that cannot be
        read), else the prepared miss."""
        prep = self.cached.prepare(job.source, job.stage, root=job.root, options=self.options_of(job))
        if isinstance(prep, CompileResult):
            return prep
        return self.cached.cached_result(prep) or prep

    def finish(self, job: ShaderJob, result: CompileResult, baseline: CompileResult | None = None) -> ShaderOutcome:
        """The result written to the job's output (and depfile), or with
        --check compared with it. ``baseline``: --report-size's compile of
        the job, compiled here when not given (in a worker, for a miss)."""
        output = self.out_dir / job.output_rel
        result = self._werror(result)
        status = ShaderStatus.FAILED if not result.ok else (
            ShaderStatus.CACHED if result.cached else ShaderStatus.COMPILED)
        report = ShaderReport(job, status, result.seconds, result.diagnostics, output, includes=result.includes,
                              probes=result.probes, size=len(result.spirv), key=result.key)
        outcome = ShaderOutcome(report)
        if not result.ok:
            return outcome
        if self.baseline is not None:
            report.baseline_size = self._baseline_size(job, baseline)
        dep_data = self._depfile(job, output, result, report)
        # the manifest needs only the digest: holding every module until the end costs memory
        digest = (file_digest(result.spirv), len(result.spirv))
        if self.settings.check:
            report.changed = needs_write(output, result.spirv)
            outcome.dep_changed = dep_data is not None and needs_write(depfile_of(output), dep_data)
        else:
            self._write(outcome, output, result.spirv, digest, dep_data)
        outcome.digest = digest
        return outcome

    def _werror(self, result: CompileResult) -> CompileResult:
        """--Werror: a result with a warning fails, its warnings as errors."""
        if not (self.settings.werror and result.ok and any(d.severity == "warning" for d in result.diagnostics)):
            return result
        return dataclasses.replace(result, spirv=b"", diagnostics=[
            dataclasses.replace(d, severity="error", message=d.message + " (--Werror)")
            if d.severity == "warning" else d for d in result.diagnostics])

    def baseline_of(self, job: ShaderJob) -> CompileOptions:
        """--report-size: the job's options with the profile's default flags."""
        return dataclasses.replace(self.options_of(job) or self.settings.options, optimize=None, strip=None)

    def _baseline_size(self, job: ShaderJob, b: CompileResult | None) -> int | None:
        if b is None:
            b = self.cached.compile_from_file(job.source, job.stage, root=job.root, options=self.baseline_of(job))
        return len(b.spirv) if b.ok else None

    def _depfile(self, job: ShaderJob, output: Path, result: CompileResult, report: ShaderReport) -> bytes | None:
        """The shader's depfile (None without --depfile, or with a warning
        when a path cannot be written in one)."""
        s = self.settings
        if not s.depfile:
            return None
        deps = [s.dep_path(job.source)] + [s.dep_path(i) for i in result.includes]
        try:
            return depfile_text(s.dep_path(output, output=True), deps).encode()
        except ValueError as e:
            report.diagnostics = report.diagnostics + [Diagnostic(str(job.source), None, "warning",
                                                                  f"depfile not written: {e}")]
            return None

    def _write(self, outcome: ShaderOutcome, output: Path, spirv: bytes, digest: tuple[str, int],
               dep_data: bytes | None) -> None:
        """Write the output (journaled first) and its depfile; the report
        fails when they cannot be written."""
        report = outcome.report
        try:
            report.changed = needs_write(output, spirv)
            if report.changed:
                self.journal.append(outcome.job.output_rel, manifest_entry(self.cached, outcome.job, digest))
                output.parent.mkdir(parents=True, exist_ok=True)
                atomic_write(output, spirv)
            if dep_data is not None:
                write_if_changed(depfile_of(output), dep_data)
                outcome.dep_digest = file_digest(dep_data)
        except OSError as e:
            report.status = ShaderStatus.FAILED
            report.diagnostics.append(Diagnostic(str(output), None, "error", f"cannot write output: {e.strerror}"))


def miss_compiler(writer: OutputWriter, outcomes: Outcomes, session: SessionWorkers | None = None) -> MissCompiler:
    """The workers that compile the build's misses, each through ``writer``
    (``session``: a long-lived process's workers, forked already)."""
    jobs = outcomes.jobs
    return MissCompiler(writer.cached, lambda i, result: writer.finish(jobs[i], result),
                        lambda i: writer.lookup(jobs[i]), writer.settings.jobs, stop=lambda: outcomes.stop,
                        total=len(jobs), limits=(writer.settings.compile_timeout, writer.settings.compile_memory),
                        session=session)


def compile_misses(misses: MissCompiler, outcomes: Outcomes, out_dir: Path, writer: OutputWriter) -> None:
    """Compile every miss handed to ``misses`` (forked processes once there
    are enough of them, else threads); a miss that --fail-fast kept from
    starting is skipped. Then --report-size's baselines of the cache hits,
    in the crash-isolating pool too: one whose compile crashes fails its
    shader, as a crash of its own compile does."""
    for i, outcome in misses.results():
        outcomes.done(i, ShaderOutcome.skipped(outcomes.jobs[i], out_dir) if outcome is None else outcome)
    hits, writer.measured = writer.measured, []
    if not hits:
        return
    from .workers import compile_each

    jobs, lost = outcomes.jobs, set[int]()
    baselines = compile_each(writer.cached, [(jobs[i].source, jobs[i].stage, jobs[i].root,
                                              writer.baseline_of(jobs[i])) for i, _ in hits],
                             writer.settings.jobs, misses.limits, misses.session, lost)
    for n, ((i, result), b) in enumerate(zip(hits, baselines)):
        if outcomes.stop:
            outcomes.done(i, ShaderOutcome.skipped(jobs[i], out_dir))
        elif n in lost:
            outcomes.done(i, writer.finish(jobs[i], dataclasses.replace(result, spirv=b"", diagnostics=b.diagnostics,
                                                                        cached=False)))
        else:
            outcomes.done(i, writer.finish(jobs[i], result, b))
