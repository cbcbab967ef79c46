"""What a no-op build of the same command would report right after this
one, so that cli/noop.py can leave its record now and even the first
no-op after a build, successful or failed, is a replay.

A no-op right after a build serves every shader that succeeded from the
build index this build left, and looks every failed one up in the
content-hash cache, which keeps failures: the same diagnostics, the same
exit code. The forecast holds those reports, the stats.log line that no-op
would append, and the XXH3 of every file this build wrote or read whose
stat may be too young to stand for its content (the outputs, their
depfiles, the manifest and its depfile, the index): each is the digest of the bytes the
build used, never of what is on disk when the record is written.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any

from ..compile.types import CompileResult
from .index import TOUCH_EVERY_NS, BuildIndex
from .outcome import ShaderOutcome
from .outputs import MANIFEST
from .report import ShaderReport, ShaderStatus

if TYPE_CHECKING:
    from .produce import OutputWriter


def forecast(index: BuildIndex, writer: OutputWriter, outcomes: list[ShaderOutcome], logged: dict[str, Any] | None,
             warnings: list[str], manifest_xxh3: str | None, tree_depfile_xxh3: str | None) -> dict[str, Any] | None:
    """The no-op that would follow this build: {"shaders": its reports,
    "warnings", "log": its stats.log counters or None, "digests": {path:
    XXH3 of the bytes this build left there}, "index": the index file,
    "touch_due_ns": when its LRU touch falls due}; None when it cannot be
    known (--fail-fast skipped a shader, a failure the cache did not keep,
    a job the index left out, a warning a compile may have caused)."""
    settings, cached = writer.settings, writer.cached
    if settings.check and not all(o.report.from_index for o in outcomes):
        return None      # --check writes nothing: only a no-op itself knows what the next one sees
    if settings.werror and any(o.report.diagnostics for o in outcomes):
        return None      # --Werror turns a cached warning into a failure on each run
    compiled = cached.disk.stats["misses"] > 0
    before, warned = dict(cached.disk.stats), len(cached.warnings)
    digests: dict[str, str] = {}
    shaders: list[ShaderReport] = []
    for o in outcomes:
        r = o.report
        if o.ok:
            e = index.jobs.get(r.job.output_rel)
            if e is None or o.digest is None or e.get("xxh3") != o.digest[0] or e.get("key") != r.key:
                return None
            incs, probes = index.includes(e)
            shaders.append(ShaderReport(r.job, ShaderStatus.CACHED, 0.0, index.diagnostics(e), r.output,
                                        includes=incs, probes=probes, size=e["size"], key=e["key"], from_index=True))
            digests[str(r.output)] = e["xxh3"]
            if e.get("dep") is not None:
                digests[str(r.output) + ".d"] = e["dep"][1]
        elif r.status == ShaderStatus.FAILED:
            # the lookup the no-op will make: the cached failure, or a miss that is compiled again
            found = writer.lookup(r.job)
            if not isinstance(found, CompileResult) or not found.cached or found.ok:
                return None
            shaders.append(writer.finish(r.job, found).report)
        else:
            return None
    if len(cached.warnings) > warned:
        return None
    # the settings' notes (a SRC outside the project) come from the invocation: every run repeats them
    if (compiled or not all(s.from_index for s in (o.report for o in outcomes) if s.status != ShaderStatus.FAILED)) \
            and any(w not in settings.notes for w in warnings):
        return None      # a warning of a compile or of a cache read, which a no-op may not repeat
    log = None
    if logged is not None:
        looked_up = {k: v - before[k] for k, v in cached.disk.stats.items()}
        log = {**logged, **looked_up, "index_hits": sum(1 for s in shaders if s.from_index)}
    if index.xxh3 is not None:
        digests[str(index.path)] = index.xxh3
    if manifest_xxh3 is not None:
        digests[str(writer.out_dir / MANIFEST)] = manifest_xxh3
    if tree_depfile_xxh3 is not None:
        digests[str(writer.out_dir / MANIFEST) + ".d"] = tree_depfile_xxh3
    return {"shaders": shaders, "warnings": list(warnings), "log": log, "digests": digests,
            "index": str(index.path), "touch_due_ns": index.touched_ns + TOUCH_EVERY_NS}
