"""The pipelines result cache under ``<cache>/pipelines/``: verdicts by
result_key, so that an unchanged pipeline never reaches the driver, and
the driver identity last seen for an environment fingerprint."""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Any


from .. import __version__
from ..cache.files import atomic_write, content_digest
from ..cache.layout import CacheLayout
from .features import Needs
from .model import PipelineDesc
from .report import PipelineResult

RESULT_FORMAT = 2
# verdicts that depend only on the description, the SPIR-V, the driver and
# the tool, recorded so that an unchanged pipeline never reaches the driver
RECORDED = ("ok", "unsupported", "skipped")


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
    """The digest of everything a verdict depends on: the description (not
    its line), the SPIR-V of its shaders, the driver identity, its needs
    and the tool."""
    desc = _desc_json(p, base)
    desc.pop("line", None)
    blob = json.dumps({"format": RESULT_FORMAT, "tool": __version__, "kind": type(p).__name__, "desc": desc,
                       "spirv": {s.variant: spirv_digests[s.variant] for s in p.shaders()},
                       "driver": driver, "needs": needs.to_json()}, sort_keys=True, default=str)
    return content_digest(blob.encode())


class ResultStore:
    """``<cache>/pipelines/``: passes by key, and the driver identity last
    seen for an environment fingerprint, with what it is known to lack."""

    def __init__(self, cache_dir: Path) -> None:
        self.layout = CacheLayout(cache_dir)
        self.dir = self.layout.pipelines

    def _read(self, path: Path) -> dict[str, Any] | None:
        try:
            d = json.loads(path.read_bytes())
            return d if isinstance(d, dict) and d.get("format") == RESULT_FORMAT else None
        except (OSError, ValueError):
            return None

    def _write(self, path: Path, data: dict[str, Any]) -> None:
        try:
            atomic_write(path, json.dumps({"format": RESULT_FORMAT, **data}, sort_keys=True).encode(),
                         inside=self.layout.root)     # never through a link planted in a shared cache
        except OSError:
            pass   # a cache that cannot be written costs time, never correctness

    def driver(self, fingerprint: str) -> dict[str, Any] | None:
        d = self._read(self.dir / f"device-{fingerprint}.json")
        return d.get("driver") if d else None

    def set_driver(self, fingerprint: str, driver: dict[str, Any], lacks: dict[str, bool] | None = None) -> None:
        """Record the driver, and which requirement keys it was asked for it
        lacks (merged with what earlier runs learned of the same driver)."""
        known = self.lacks(fingerprint) if self.driver(fingerprint) == driver else {}
        self._write(self.dir / f"device-{fingerprint}.json", {"driver": driver, "lacks": known | (lacks or {})})

    def lacks(self, fingerprint: str) -> dict[str, bool]:
        """Requirement key -> whether the recorded driver lacks it, for the keys asked so far."""
        d = self._read(self.dir / f"device-{fingerprint}.json")
        got = d.get("lacks") if d else None
        return {k: v for k, v in got.items() if isinstance(v, bool)} if isinstance(got, dict) else {}

    def timings(self) -> dict[str, float]:
        """Driver seconds per pipeline name from earlier runs (scheduling hints only)."""
        d = self._read(self.dir / "timings.json")
        t = d.get("timings") if d else None
        return {k: float(v) for k, v in t.items() if isinstance(v, (int, float))} if isinstance(t, dict) else {}

    def set_timings(self, timings: dict[str, float]) -> None:
        self._write(self.dir / "timings.json", {"timings": timings})

    def lookup(self, key: str) -> dict[str, Any] | None:
        """The recorded verdict for ``key``: a pass or a device-decided one."""
        d = self._read(self.layout.pipeline_verdict(key))
        return d if d is not None and d.get("status") in RECORDED else None

    def store(self, key: str, result: PipelineResult) -> None:
        self._write(self.layout.pipeline_verdict(key),
                    {"name": result.name, "status": result.status, "driver_seconds": result.driver_seconds,
                     "messages": result.messages, "sbt": result.sbt, "created": time.time()})


def driver_identity(info: dict[str, Any]) -> dict[str, Any]:
    """The fields of a device description that name the driver a verdict came from."""
    return {k: info[k] for k in ("device_name", "driver_id", "driver_name", "driver_info", "driver_version",
                                 "api_version", "vendor_id", "device_id")}
