"""Phase 4 of a build, record what it saw: the build index (what the next
no-op build stats instead of reading), the shared blobs of identical
variants, the cache's run log and its trim to max_size, and the stamp."""
from __future__ import annotations

from typing import Any

from ..cache.compiler import CachedShaderCompiler
from ..errors import EnvironmentError_
from ..paths import display
from .identical import share_blobs
from .index import BuildIndex, IndexRecord
from .outcome import ShaderOutcome
from .report import BuildReport, ShaderStatus
from .settings import BuildSettings


def record_index(index: BuildIndex, settings: BuildSettings, cached: CachedShaderCompiler,
                 outcomes: list[ShaderOutcome], served: list[str], run_start_ns: int, manifest_changed: bool) -> None:
    """Rewrite the build index when this run saw anything it does not hold
    (a shader it did not serve, an output verified by its bytes, a changed
    job list or manifest); refresh the LRU clock of the entries it served
    at most hourly."""
    touch = index.needs_touch(run_start_ns)
    if touch:
        for k in served:
            cached.disk.touch(k)
    records = [_record(o) for o in outcomes if o.ok and o.key
               and not (settings.depfile and o.dep_digest is None)]
    slow = any(not o.report.from_index for o in outcomes if o.report.status != ShaderStatus.FAILED)
    jobs_changed = set(index.jobs) != {r[0].output_rel for r in records}
    if slow or touch or index.dirty_outputs or manifest_changed or jobs_changed:
        index.write(run_start_ns, records, touch)


def _record(o: ShaderOutcome) -> IndexRecord:
    r = o.report
    assert o.digest is not None and r.key is not None
    return (r.job, r.output, r.key, o.digest[0], o.digest[1], [str(p) for p in r.includes],
            [str(p) for p in r.probes], o.dep_digest, r.diagnostics)


def share_identical(cached: CachedShaderCompiler, groups: list[list[ShaderOutcome]]) -> None:
    """Identical variants' cache entries share one blob (not with --check)."""
    if groups and cached.disk.writable:
        share_blobs(cached.disk.dir, groups)


def log_and_trim(settings: BuildSettings, cached: CachedShaderCompiler, outcomes: list[ShaderOutcome],
                 seconds: float, warnings: list[str], interrupted: bool = False) -> dict[str, Any] | None:
    """Log this run's cache counters; trim the cache when it outgrew max_size
    (a warning says what went), unless the run was ``interrupted`` (logged
    as such). Returns the counters logged."""
    from ..cache import manage

    disk = cached.disk
    if not disk.writable or not disk.dir.is_dir():
        return None
    record = {"command": "build", "shaders": len(outcomes), "seconds": round(seconds, 4), **disk.stats,
              "index_hits": sum(1 for o in outcomes if o.report.from_index), **cached.remote_stats}
    if interrupted:
        record["interrupted"] = True
    manage.log_run(disk.dir, record)
    if settings.max_size and disk.stats["stored"] and not interrupted:
        size = manage.total_size(disk.dir)
        if size > settings.max_size:
            got = manage.trim(disk.dir, settings.max_size)
            n = got["removed"]
            warnings.append(f"{display(disk.dir)}: the cache held {manage.human_size(size)}, over max_size "
                            f"{manage.human_size(settings.max_size)}; evicted {n} least recently used "
                            f"entr{'y' if n == 1 else 'ies'}")
    return record


def touch_stamp(settings: BuildSettings, report: BuildReport) -> None:
    """Touch --stamp after a successful build (make has no restat)."""
    if settings.stamp is None or settings.check or report.return_code != 0:
        return
    try:
        settings.stamp.parent.mkdir(parents=True, exist_ok=True)
        settings.stamp.touch()
    except OSError as e:
        raise EnvironmentError_(f"cannot touch the stamp {display(settings.stamp)}: {e.strerror}",
                                hint="choose a writable path with --stamp") from e
