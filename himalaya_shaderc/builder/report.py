"""What a build reports: one ShaderReport per shader, one BuildReport for
the run, and their JSON (``build --json``). Paths are absolute; to_json and
displayed() write them as the user types them."""
from __future__ import annotations

import dataclasses
import enum
from pathlib import Path
from typing import Any

from ..compile.types import Diagnostic
from ..errors import EXIT_CHECK_COMPILE_FAILED, EXIT_FAILED, EXIT_OK
from ..paths import display, display_text
from .plan import ShaderJob


class ShaderStatus(enum.StrEnum):
    """How a shader came out of a build (its JSON "status")."""
    COMPILED = "compiled"
    CACHED = "cached"       # from the build index or the content-hash cache
    FAILED = "failed"       # it keeps its last good output
    SKIPPED = "skipped"     # --fail-fast stopped the build before it


@dataclasses.dataclass
class ShaderReport:
    job: ShaderJob
    status: ShaderStatus
    seconds: float
    diagnostics: list[Diagnostic]
    output: Path
    changed: bool = False
    includes: list[Path] = dataclasses.field(default_factory=list)
    probes: list[Path] = dataclasses.field(default_factory=list)
    size: int = 0
    key: str | None = None
    baseline_size: int | None = None   # the profile's default flags, when --strip/--optimize changed them
    from_index: bool = False           # served by the build index: a stat per file, nothing read

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "source": display(self.job.source), "stage": self.job.stage.value, "status": self.status.value,
            "output": display(self.output), "seconds": round(self.seconds, 6), "bytes": self.size,
            "key": self.key, "diagnostics": [diag_json(d) for d in self.diagnostics]}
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


def diag_json(d: Diagnostic) -> dict[str, object]:
    """A diagnostic's JSON, its paths as the user types them."""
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
    # what a no-op right after this build would report (builder/forecast.py),
    # which cli/noop.py records for its replay
    noop: dict[str, Any] | None = None

    def output_shown(self, rel: str) -> str:
        """An output named relative to OUT (removed, check_changes) as the user types it."""
        return display(self.out_dir / rel) if self.out_dir is not None else rel

    def count(self, status: ShaderStatus | str) -> int:
        return sum(1 for s in self.shaders if s.status == status)

    @property
    def failed(self) -> int:
        return self.count(ShaderStatus.FAILED)

    @property
    def return_code(self) -> int:
        """The exit status (errors.EXIT_CODES): OK, or FAILED when a shader
        failed or (--check) an output would change or be removed; with
        --check a shader that failed to compile is CHECK_COMPILE_FAILED, so
        a script tells the two apart without --json."""
        if self.failed:
            return EXIT_CHECK_COMPILE_FAILED if self.check else EXIT_FAILED
        if self.check and (self.check_changes or self.removed):
            return EXIT_FAILED
        return EXIT_OK

    @property
    def shader_warnings(self) -> int:
        """Warning diagnostics over every shader (compiled or replayed from the cache)."""
        return sum(1 for s in self.shaders for d in s.diagnostics if d.severity == "warning")

    @property
    def bytes(self) -> int:
        return sum(s.size for s in self.shaders if s.status in (ShaderStatus.COMPILED, ShaderStatus.CACHED))

    @property
    def bytes_saved(self) -> int | None:
        """Bytes saved by --strip / --optimize against the profile's default
        flags (None when the defaults were used)."""
        saved = [s.baseline_size - s.size for s in self.shaders if s.baseline_size is not None]
        return sum(saved) if saved else None

    def to_json(self) -> dict[str, Any]:
        return {"shaders": [s.to_json() for s in self.shaders],
                "summary": {"compiled": self.count(ShaderStatus.COMPILED), "cached": self.count(ShaderStatus.CACHED),
                            "failed": self.failed, "skipped": self.count(ShaderStatus.SKIPPED),
                            "seconds": round(self.seconds, 6),
                            "bytes": self.bytes, "bytes_saved": self.bytes_saved,
                            "removed": self.removed,
                            "identical_variants": self.identical,
                            "would_change": self.check_changes, "warnings": self.warnings,
                            "shader_warnings": self.shader_warnings}}
