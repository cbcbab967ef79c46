"""File utilities every writer of the cache and of outputs shares: the
atomic write (given a fault plan in tests), the content digest and a
stat-keyed memo of digests.

A write goes to a unique temp file beside its target, then os.replace: a
reader sees the old file or the new one, never half of one, and a writer
killed mid-way leaves only a ``.<name>.<random>.tmp`` that ``cache verify``
and the output reconciler clean up later.
"""
from __future__ import annotations

import os
import threading
from pathlib import Path

import xxhash

from ..faults import NO_FAULTS, FaultPlan



def temp_path(path: Path, tag: str) -> Path:
    """The temp file ``.<name>.<tag>.tmp`` beside ``path``: hidden, and
    swept as a killed writer's debris once old."""
    return path.with_name(f".{path.name}.{tag}.tmp")


def _create_temp(path: Path) -> tuple[int, str]:
    """A new, unique ``.<name>.<random>.tmp`` beside ``path``, created with
    mode 0666 less the umask, as any tool creates its files (mkstemp's 0600
    would hide outputs and a shared cache from other users)."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0)
    for _ in range(100):
        tmp = str(temp_path(path, os.urandom(6).hex()))
        try:
            return os.open(tmp, flags, 0o666), tmp
        except FileExistsError:
            continue
    raise FileExistsError(f"no unique temp file name beside {path}")


def atomic_write(path: Path, data: bytes, faults: FaultPlan | None = None) -> None:
    """Write ``data`` to ``path`` through a unique temp file in the same
    folder; ``faults`` (tests only) decides how the temp file is written."""
    fd, tmp = _create_temp(path)
    try:
        with os.fdopen(fd, "wb") as f:
            (faults or NO_FAULTS).write(f, path, data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def file_digest(data: bytes) -> str:
    """The hex XXH3-64 of ``data``: what ``.meta`` files record of a file."""
    return xxhash.xxh3_64_hexdigest(data)


class FileHashes:
    """Digests of files seen in this run, keyed by their stat, thread-safe."""

    def __init__(self) -> None:
        self._memo: dict[str, tuple[tuple[int, int, int, int, int], str]] = {}
        self._lock = threading.Lock()

    def digest(self, path: Path, st: os.stat_result | None = None) -> tuple[str, os.stat_result]:
        """``path``'s digest and stat; hashed again only when its size,
        mtime, ctime, inode or device differ from the last time (a file
        moved in by ``mv`` keeps the first three)."""
        st = st or os.stat(path)
        sig = (st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev)
        key = str(path)
        hit = self._memo.get(key)
        if hit is not None and hit[0] == sig:
            return hit[1], st
        d = file_digest(path.read_bytes())
        with self._lock:
            self._memo[key] = (sig, d)
        return d, st

    def clear(self) -> None:
        with self._lock:
            self._memo.clear()
