"""What a pipelines check returns: one PipelineResult per pipeline and the
CheckReport around them, with the JSON document ``pipelines --json``
prints and the exit status."""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from ..errors import EXIT_FAILED, EXIT_OK
from .junit import junit_report

STATUSES = ("ok", "cached", "failed", "unsupported", "skipped")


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
    target_env: str = ""      # the Vulkan version the shaders were built for

    def count(self, status: str) -> int:
        return sum(1 for r in self.results if r.status == status)

    @property
    def return_code(self) -> int:
        return EXIT_FAILED if self.count("failed") or self.count("unsupported") else EXIT_OK

    def to_json(self) -> dict[str, Any]:
        dev = None
        if self.device:
            dev = {k: self.device[k] for k in ("device_name", "driver_name", "driver_info", "api_version")
                   if k in self.device}
        return {"pipelines": [r.to_json() for r in self.results],
                "summary": {s: self.count(s) for s in STATUSES} | {
                    "seconds": round(self.seconds, 6),
                    "driver_seconds": round(sum(r.driver_seconds for r in self.results), 6),
                    "device": dev, "enabled": self.enabled, "target_env": self.target_env,
                    "warnings": self.warnings,
                    "worker_restarts": self.restarts}}

    def junit(self) -> str:
        """A JUnit XML report: one testcase per pipeline."""
        return junit_report(self)


def message(text: str, severity: str = "error", vuid: str = "", **where: Any) -> dict[str, Any]:
    """One entry of a result's ``messages``, shaped as the layer's are;
    ``where`` is what it concerns in the description: ``pipeline`` (its
    name as written), ``key``, ``file`` and ``line``."""
    return {"severity": severity, "vuid": vuid, "message": text} | where


def where(m: dict[str, Any]) -> str:
    """``FILE:LINE: pipeline 'NAME', key 'KEY': `` for a message that names
    them; empty for one that does not."""
    parts = [f"pipeline '{m['pipeline']}'"] if m.get("pipeline") else []
    parts += [f"key '{m['key']}'"] if m.get("key") else []
    at = f"{m['file']}:{m['line']}: " if m.get("file") and m.get("line") else ""
    return at + (", ".join(parts) + ": " if parts else "")
