"""What a build knows of each shader as it goes through the phases.

A ShaderOutcome is the shader's report (what the user sees) plus what the
later phases need of it: the digest of the output written (the manifest and
the index need only that, never the bytes) and the depfile's. Outcomes
collects them in job order, calls the progress callback and decides when
--fail-fast stops the build."""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Callable

from .plan import ShaderJob
from .report import ShaderReport, ShaderStatus

Progress = Callable[[ShaderReport, int, int], None]     # (report, shaders done, shaders in the build)


@dataclasses.dataclass
class ShaderOutcome:
    report: ShaderReport
    digest: tuple[str, int] | None = None   # (xxh3, size) of the output, once it is in place or checked
    dep_digest: str | None = None           # xxh3 of the shader's depfile, once written (or as recorded)
    dep_changed: bool = False               # --check: the depfile would change

    @property
    def job(self) -> ShaderJob:
        return self.report.job

    @property
    def key(self) -> str | None:
        return self.report.key

    @property
    def ok(self) -> bool:
        """The output is in place (compiled or cached), and its digest known."""
        return self.report.status != ShaderStatus.FAILED and self.digest is not None

    @classmethod
    def skipped(cls, job: ShaderJob, out_dir: Path) -> "ShaderOutcome":
        """A shader not attempted: --fail-fast stopped the build (not a failure of its own)."""
        return cls(ShaderReport(job, ShaderStatus.SKIPPED, 0.0, [], out_dir / job.output_rel))


class Outcomes:
    """One slot per job, filled as the serve and compile phases finish them."""

    def __init__(self, jobs: list[ShaderJob], keep_going: bool, progress: Progress | None) -> None:
        self.jobs = jobs
        self.keep_going = keep_going
        self.progress = progress
        self.stop = False           # --fail-fast: a shader failed, start no other
        self._slots: list[ShaderOutcome | None] = [None] * len(jobs)
        self._finished = 0

    def done(self, i: int, outcome: ShaderOutcome) -> None:
        self._slots[i] = outcome
        if outcome.report.status == ShaderStatus.FAILED and not self.keep_going:
            self.stop = True
        self._finished += 1
        if self.progress is not None:
            self.progress(outcome.report, self._finished, len(self.jobs))

    def all(self) -> list[ShaderOutcome]:
        """Every outcome, in job order (a job never finished has none)."""
        return [o for o in self._slots if o is not None]
