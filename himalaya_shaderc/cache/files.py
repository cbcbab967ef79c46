"""File utilities every writer of the cache and of outputs shares: the
atomic write (given a fault plan in tests), the digests and a stat-keyed
memo of content digests.

A write goes to a unique temp file beside its target, then os.replace: a
reader sees the old file or the new one, never half of one, and a writer
killed mid-way leaves only a temp file ``.<name>.hsc-<12 hex>.tmp`` that
``cache verify`` and the output reconciler clean up later. They remove only
names of exactly that form (``is_temp_name``): a user's ``.notes.tmp`` is
not ours.
"""
from __future__ import annotations

import errno
import os
import re
import threading
import time
from pathlib import Path

import blake3
import xxhash

from ..faults import NO_FAULTS, FaultPlan
from .racy import racy



_TEMP_NAME = re.compile(r"\..+\.hsc-[0-9a-f]{12}\.tmp")


def temp_path(path: Path, tag: str | None = None) -> Path:
    """The temp file ``.<name>.hsc-<tag>.tmp`` beside ``path`` (``tag``: 12
    hex digits, random when not given): hidden, and swept as a killed
    writer's debris once old."""
    if tag is None:
        tag = os.urandom(6).hex()
    elif not re.fullmatch(r"[0-9a-f]{12}", tag):
        raise ValueError(f"a temp file's tag is 12 hex digits, not {tag!r}")
    return path.with_name(f".{path.name}.hsc-{tag}.tmp")


def is_temp_name(name: str) -> bool:
    """Whether ``name`` is a temp file that ``temp_path`` makes: the only
    temp files any sweep removes."""
    return _TEMP_NAME.fullmatch(name) is not None


# The temp files this process is writing now, (name, folder descriptor or
# None): a worker told to stop removes them before it exits (remove_in_flight).
IN_FLIGHT: set[tuple[str, int | None]] = set()


def remove_in_flight() -> None:
    """Remove the temp files being written now: for a process that ends at
    once, from a signal handler, without unwinding its stack."""
    for name, dir_fd in list(IN_FLIGHT):
        try:
            os.unlink(name, dir_fd=dir_fd)
        except OSError:
            pass


def _create_temp(path: Path, dir_fd: int | None = None) -> tuple[int, str]:
    """A new, unique ``temp_path`` beside ``path`` (its name only, in the
    folder ``dir_fd`` when given), created with mode 0666 less the umask, as
    any tool creates its files (mkstemp's 0600 would hide outputs and a
    shared cache from other users). The name is in IN_FLIGHT before the file
    exists, so a stop that lands once it does finds it; the caller discards
    it."""
    flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
    for _ in range(100):
        tmp = temp_path(path)
        name = tmp.name if dir_fd is not None else str(tmp)
        IN_FLIGHT.add((name, dir_fd))
        try:
            return os.open(name, flags, 0o666, dir_fd=dir_fd), name
        except FileExistsError:
            IN_FLIGHT.discard((name, dir_fd))
            continue
        except BaseException:
            IN_FLIGHT.discard((name, dir_fd))
            raise
    raise FileExistsError(f"no unique temp file name beside {path}")


_DIR_FLAGS = os.O_RDONLY | os.O_DIRECTORY | os.O_CLOEXEC


def open_folder_inside(root: Path, folder: Path, make: bool = True) -> int:
    """A descriptor of ``folder``, opened from ``root`` one name at a time
    with none of them followed if it is a link (``root`` itself may be one:
    the user chose it), making those missing when ``make``: a link planted
    inside ``root`` never leads a write outside it. Raises OSError (ELOOP
    or ENOTDIR for a link; EXDEV when ``folder`` is not under ``root``)."""
    try:
        parts = Path(folder).relative_to(root).parts
    except ValueError:
        raise OSError(errno.EXDEV, f"not inside the cache folder {root}", str(folder)) from None
    fd = os.open(root, _DIR_FLAGS)
    try:
        for part in parts:
            try:
                sub = os.open(part, _DIR_FLAGS | os.O_NOFOLLOW, dir_fd=fd)
            except FileNotFoundError:
                if not make:
                    raise
                try:
                    os.mkdir(part, 0o777, dir_fd=fd)
                except FileExistsError:
                    pass
                sub = os.open(part, _DIR_FLAGS | os.O_NOFOLLOW, dir_fd=fd)
            os.close(fd)
            fd = sub
    except BaseException:
        os.close(fd)
        raise
    return fd


def atomic_write(path: Path, data: bytes, faults: FaultPlan | None = None, inside: Path | None = None) -> None:
    """Write ``data`` to ``path`` through a unique temp file in the same
    folder; ``faults`` (tests only) decides how the temp file is written.
    ``inside`` (a cache folder): ``path``'s folders below it are made when
    missing and never followed if they are links (``open_folder_inside``),
    and the write and rename go through that folder's descriptor."""
    dir_fd = open_folder_inside(inside, path.parent) if inside is not None else None
    try:
        fd, tmp = _create_temp(path, dir_fd)
        try:
            with os.fdopen(fd, "wb") as f:
                (faults or NO_FAULTS).write(f, path, data)
            os.replace(tmp, path.name if dir_fd is not None else path, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
        except BaseException:
            try:
                os.unlink(tmp, dir_fd=dir_fd)
            except OSError:
                pass
            raise
        finally:
            IN_FLIGHT.discard((tmp, dir_fd))
    finally:
        if dir_fd is not None:
            os.close(dir_fd)


def file_digest(data: bytes) -> str:
    """The hex XXH3-64 of ``data``: a fast check that an output or a record
    this tool wrote still holds the bytes it wrote."""
    return xxhash.xxh3_64_hexdigest(data)


def content_digest(data: bytes) -> str:
    """The hex BLAKE3 of ``data``: the digest that decides a cache hit (of
    an include's bytes in a ``.meta``, and of the ``.spv``). Cryptographic,
    so that no crafted file can pass for another; XXH3 (``file_digest``)
    only checks our own outputs and records, where nothing is decided by
    content that someone else may have chosen."""
    return blake3.blake3(data).hexdigest()


class FileHashes:
    """Content digests of files seen in this run, keyed by their stat,
    thread-safe."""

    def __init__(self) -> None:
        self._memo: dict[str, tuple[tuple[int, int, int, int, int], str]] = {}
        self._lock = threading.Lock()

    def digest(self, path: Path, st: os.stat_result | None = None) -> tuple[str, os.stat_result]:
        """``path``'s content digest and the stat of the bytes hashed;
        hashed again only when its size, mtime, ctime, inode or device
        differ from the last time (a file moved in by ``mv`` keeps the first
        three). A file written too shortly before it was read to prove that
        it was not written again with the same stat (cache.racy) is not
        remembered: the next call reads it again."""
        st = st or os.stat(path)
        key = str(path)
        hit = self._memo.get(key)
        if hit is not None and hit[0] == _sig(st):
            return hit[1], st
        read_ns = time.time_ns()
        data, st = read_with_stat(path)
        d = content_digest(data)
        if not racy(max(st.st_mtime_ns, st.st_ctime_ns), read_ns):
            with self._lock:
                self._memo[key] = (_sig(st), d)
        return d, st

    def clear(self) -> None:
        with self._lock:
            self._memo.clear()


def read_with_stat(path: Path) -> tuple[bytes, os.stat_result]:
    """``path``'s bytes and the stat of the file they were read from (not
    of whatever the path named a moment before)."""
    with open(path, "rb") as f:
        return f.read(), os.fstat(f.fileno())


def _sig(st: os.stat_result) -> tuple[int, int, int, int, int]:
    return (st.st_size, st.st_mtime_ns, st.st_ctime_ns, st.st_ino, st.st_dev)
