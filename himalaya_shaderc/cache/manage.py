"""Keeping the disk cache in bounds: stats, LRU trim, clear, verify.

Last use is the ``.meta`` file's mtime, bumped on every disk hit (one
utime call). Trim deletes an entry's ``.meta`` before its ``.spv``; a build
reading at the same moment either finds no ``.meta`` (a miss) or a
``.meta`` whose ``.spv`` is gone or does not match its recorded hash (a
miss): it is never handed half an entry. Run statistics are one JSON line
per build, appended to ``stats.log`` with a single O_APPEND write.
"""
from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path
from typing import Any, Iterator

from .entry import EntryState, judge, parse_meta, read_file
from .files import atomic_write
from ..errors import UsageError
from .layout import (AUX_DIRS, ENTRY_SUFFIXES, SLOTS, CacheLayout, append_stats_line, foreign_files, is_aux_file,
                     is_entry_file, is_key_dir, is_temp_file, key_dir_lock, not_a_cache, slot_stem)

STATS_KEEP = 1000          # lines kept in stats.log by trim
TMP_AGE_S = 3600           # temp files older than this are debris of a killed writer


@dataclasses.dataclass
class Entry:
    key: str
    files: list[Path]
    size: int
    last_use: float        # .meta mtime (bumped on hits)
    created: float | None = None

    @property
    def is_record(self) -> bool:
        """An auxiliary JSON record (a build index, a pipeline verdict), not a shader entry."""
        return "/" in self.key


def iter_entries(cache_dir: Path) -> Iterator[Entry]:
    """Every shader entry (``.meta`` + ``.spv``, or an orphan file) and every
    auxiliary record, with its size and last use."""
    try:
        top = list(os.scandir(cache_dir))
    except OSError:
        return
    for d in top:
        if d.is_dir(follow_symlinks=False) and is_key_dir(d.name):
            groups: dict[str, list[os.DirEntry[str]]] = {}
            try:
                for f in os.scandir(d.path):
                    if f.is_file(follow_symlinks=False) and is_entry_file(d.name, f.name):
                        groups.setdefault(_group_of(f.name), []).append(f)
            except OSError:
                continue
            for key, files in groups.items():
                size = 0
                mtimes: dict[str, float] = {}
                for f in files:
                    try:
                        st = f.stat(follow_symlinks=False)
                    except OSError:
                        continue
                    size += st.st_size
                    ext = f.name.rsplit(".", 1)[-1]      # a key's older results share its LRU clock
                    mtimes[ext] = max(mtimes.get(ext, 0.0), st.st_mtime)
                if not mtimes:
                    continue
                last = mtimes.get("meta", max(mtimes.values()))       # bumped on every hit
                created = mtimes.get("spv", mtimes.get("meta", last))  # never touched after the write
                yield Entry(key, [Path(f.path) for f in files], size, last, created)
        elif d.is_dir(follow_symlinks=False) and d.name in AUX_DIRS:
            for root, _, names in os.walk(d.path):
                rel = Path(root).relative_to(d.path)
                for n in names:
                    if not is_aux_file(d.name, (rel / n).as_posix()):
                        continue
                    p = Path(root, n)
                    try:
                        st = p.stat()
                    except OSError:
                        continue
                    yield Entry(f"{d.name}/{n}", [p], st.st_size, st.st_mtime, st.st_mtime)


def _remove(entry: Entry) -> int:
    """Delete an entry, ``.meta`` first. A shader entry goes under its
    folder's lock, whole slot pairs at a time (a pair listed half-way
    through a write loses both files, never one). Returns bytes freed."""
    if "/" in entry.key:
        return _unlink_all(entry.files)
    with key_dir_lock(entry.files[0].parent):
        return _unlink_all(_whole_pairs(entry.files))


def _whole_pairs(files: list[Path]) -> list[Path]:
    """``files`` with the other half of each slot pair among them."""
    out = dict.fromkeys(files)
    for f in files:
        for ext in ENTRY_SUFFIXES:
            if f.suffix == f".{ext}":
                stem = f.name[:-len(f.suffix)]
                out.update(dict.fromkeys(f.with_name(f"{stem}.{e}") for e in ENTRY_SUFFIXES))
    return list(out)


def _unlink_all(files: list[Path]) -> int:
    freed = 0
    for f in sorted(files, key=lambda p: 0 if p.name.endswith(".meta") else 1):
        try:
            size = os.lstat(f).st_size
            os.unlink(f)
            freed += size
        except FileNotFoundError:
            pass
    return freed


def total_size(cache_dir: Path) -> int:
    return sum(e.size for e in iter_entries(cache_dir))


def require_cache(cache_dir: Path) -> None:
    """Raise UsageError unless ``cache_dir`` is a cache of ours (tagged, or
    adopted now: ``layout.not_a_cache``): trim, clear and verify change
    nothing anywhere else."""
    why = not_a_cache(cache_dir, adopt=True)
    if why is not None:
        raise UsageError(f"{cache_dir}: {why}", hint="pass --cache-dir with the folder a build uses as its cache "
                                                     "(the config file's cache_dir, else cache/)")


def trim(cache_dir: Path, max_size: int) -> dict[str, int]:
    """Evict least recently used entries until the cache holds at most
    ``max_size`` bytes. Returns {"removed" (shader entries), "records"
    (auxiliary records removed), "freed", "size"}. Raises UsageError for a
    folder that is no cache of ours."""
    require_cache(cache_dir)
    entries = sorted(iter_entries(cache_dir), key=lambda e: e.last_use)
    size = sum(e.size for e in entries)
    removed = records = freed = 0
    for e in entries:
        if size <= max_size:
            break
        got = _remove(e)
        size -= e.size
        freed += got
        records += e.is_record
        removed += not e.is_record
    _trim_log(cache_dir)
    return {"removed": removed, "records": records, "freed": freed, "size": max(size, 0)}


def clear(cache_dir: Path) -> dict[str, int]:
    """Remove every entry and the run log; the folder itself stays. Returns
    {"removed" (shader entries), "records" (auxiliary records), "freed"}.
    Raises UsageError for a folder that is no cache of ours."""
    require_cache(cache_dir)
    removed = records = freed = 0
    for e in list(iter_entries(cache_dir)):
        freed += _remove(e)
        records += e.is_record
        removed += not e.is_record
    try:
        os.unlink(CacheLayout(cache_dir).stats_log)
    except FileNotFoundError:
        pass
    for d in list(os.scandir(cache_dir)) if cache_dir.is_dir() else []:
        # never a link: its target's empty folders are not the cache's (os.walk does not follow links below)
        if d.is_dir(follow_symlinks=False) and (is_key_dir(d.name) or d.name in AUX_DIRS):
            for root, dirs, _ in os.walk(d.path, topdown=False):
                for sub in dirs:
                    try:
                        os.rmdir(os.path.join(root, sub))
                    except OSError:
                        pass
            try:
                os.rmdir(d.path)
            except OSError:
                pass
    return {"removed": removed, "records": records, "freed": freed}


def _rescan(e: Entry) -> Entry:
    """Entry ``e`` as its folder holds it now."""
    d = e.files[0].parent
    try:
        names = [f.name for f in os.scandir(d) if f.is_file(follow_symlinks=False) and is_entry_file(d.name, f.name)]
    except OSError:
        names = []
    return dataclasses.replace(e, files=[d / n for n in names if _group_of(n) == e.key])


def _group_of(name: str) -> str:
    """The key an entry file belongs to (a temp file is a group of its own)."""
    return name if name.startswith(".") else name.split(".", 1)[0]


def _check_entry(e: Entry) -> str | None:
    """Why entry ``e`` (a key's newest result and its older slots) is bad, or None."""
    stems = [slot_stem(e.key, n) for n in range(SLOTS)]
    slotted = {f"{stem}.{ext}" for stem in stems[1:] for ext in ("meta", "spv")}
    for stem in stems[1:]:
        files = [f for f in e.files if f.name.startswith(stem + ".") and f.name in slotted]
        if files:
            bad = _check_slot(e.key, stem, files)
            if bad:
                return bad
    return _check_slot(e.key, e.key, [f for f in e.files if f.name not in slotted])


def _check_slot(key: str, stem: str, files: list[Path]) -> str | None:
    metas = [f for f in files if f.name == f"{stem}.meta"]
    spvs = [f for f in files if f.name == f"{stem}.spv"]
    others = [f for f in files if f not in metas and f not in spvs]
    if not files:
        return None
    if others:
        tmp = [f for f in others if is_temp_file(f.name)]
        if tmp and all(time.time() - f.stat().st_mtime > TMP_AGE_S for f in tmp if f.exists()):
            return "leftover temp file"
        if not metas and not spvs:
            return None   # a write in progress
    if not metas:
        return "a .spv without its .meta"
    try:
        meta_bytes = read_file(metas[0])
    except OSError:
        return "unreadable .meta"

    def read_spv() -> bytes:
        if not spvs:
            raise FileNotFoundError(f"{stem}.spv")
        return read_file(spvs[0])

    v = judge(key, meta_bytes, read_spv)
    # a newer himalaya-shaderc's entry is not ours to judge: kept, as the build keeps it
    return None if v.state in (EntryState.INTACT, EntryState.NEWER) else v.reason


def verify(cache_dir: Path) -> dict[str, Any]:
    """Check every entry; remove the bad ones. Returns {"checked" (shader
    entries and auxiliary records), "records" (of those, the records),
    "removed", "reasons" (reason -> count), "bad" (each removed entry's
    "key", "source" (the shader it was for, None where its .meta could not
    tell) and "reason"), "not_cache_files" (left alone)}. Raises
    UsageError for a folder that is no cache of ours."""
    require_cache(cache_dir)
    checked = removed = records = 0
    reasons: dict[str, int] = {}
    bad_entries: list[dict[str, Any]] = []
    for e in list(iter_entries(cache_dir)):
        if e.is_record:
            records += 1
            bad = None
            if e.files[0].suffix == ".json":
                try:
                    json.loads(e.files[0].read_bytes())
                except (OSError, ValueError):
                    bad = "unreadable JSON record"
        else:
            bad = _check_entry(e)
            if bad:     # a write may have been moving it: judge it again, still, before removing it
                with key_dir_lock(e.files[0].parent):
                    again = _rescan(e)
                    bad = _check_entry(again) if again.files else None
                    if bad:
                        e = again
        checked += 1
        if bad:
            bad_entries.append({"key": e.key, "source": _source_of(e), "reason": bad})
            _remove(e)
            removed += 1
            reasons[bad] = reasons.get(bad, 0) + 1
    return {"checked": checked, "records": records, "removed": removed, "reasons": reasons, "bad": bad_entries,
            "not_cache_files": foreign_files(cache_dir)}


def _source_of(e: Entry) -> str | None:
    """The shader an entry was compiled from, as its newest readable .meta records it."""
    for f in sorted(e.files):
        if f.suffix == ".meta":
            try:
                meta = parse_meta(read_file(f))
            except OSError:
                continue
            source = meta.get("source") if isinstance(meta, dict) else None
            if isinstance(source, str):
                return source
    return None


def log_run(cache_dir: Path, record: dict[str, Any]) -> None:
    """Append one run's counters to stats.log (one write, O_APPEND)."""
    line = (json.dumps({"time": time.time(), **record}, sort_keys=True) + "\n").encode()
    append_stats_line(CacheLayout(cache_dir).stats_log, line)


def read_runs(cache_dir: Path, last: int = 20) -> list[dict[str, Any]]:
    try:
        lines = CacheLayout(cache_dir).stats_log.read_bytes().splitlines()[-last:]
    except OSError:
        return []
    runs = []
    for raw in lines:
        try:
            r = json.loads(raw)
            if isinstance(r, dict):
                runs.append(r)
        except ValueError:
            continue
    return runs


def _trim_log(cache_dir: Path) -> None:
    path = CacheLayout(cache_dir).stats_log
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_CLOEXEC)     # a planted link is not read
        with os.fdopen(fd, "rb") as f:
            lines = f.read().splitlines(keepends=True)
        if len(lines) > STATS_KEEP:
            atomic_write(path, b"".join(lines[-STATS_KEEP:]), inside=cache_dir)
    except OSError:
        pass


def human_size(n: int) -> str:
    """``n`` bytes for a person: 512 B, 72.7 KiB, 1.9 GiB."""
    size = float(n)
    for unit in ("B", "KiB", "MiB", "GiB"):
        if size < 1024 or unit == "GiB":
            return f"{size:.0f} {unit}" if unit == "B" else f"{size:.1f} {unit}"
        size /= 1024
    return str(n)


def stats(cache_dir: Path, last: int = 20) -> dict[str, Any]:
    """Entries, bytes, oldest and newest entry, and the counters of the
    last ``last`` runs with their hit rate."""
    shader = [e for e in iter_entries(cache_dir) if not e.is_record]
    aux = [e for e in iter_entries(cache_dir) if e.is_record]
    entries = [e for e in shader if any(f.name.endswith(".meta") for f in e.files)]
    times = [e.created or e.last_use for e in entries]
    runs = read_runs(cache_dir, last)
    sums = {k: sum(int(r.get(k, 0)) for r in runs) for k in ("index_hits", "hits", "misses", "rejected", "stored",
                                                                  "store_errors", "remote_hits", "remote_misses",
                                                                  "remote_errors", "remote_rejected", "remote_stale",
                                                                  "remote_bytes_in", "remote_bytes_out")}
    # a shader served by the build index is a hit too (it never reached the disk tier's counters)
    lookups = sums["index_hits"] + sums["hits"] + sums["misses"]
    return {"cache_dir": str(cache_dir), "entries": len(entries),
            "bytes": sum(e.size for e in shader) + sum(e.size for e in aux),
            "records": len(aux),
            "oldest": min(times) if times else None, "newest": max(times) if times else None,
            "runs": len(runs), **sums, "hit_rate": ((sums["index_hits"] + sums["hits"]) / lookups) if lookups else None,
            "last_runs": runs[-5:]}
