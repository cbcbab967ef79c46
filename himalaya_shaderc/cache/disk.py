"""The on-disk tier: a key's newest result and up to SLOTS - 1 older ones.

Each result is a ``.spv`` and a ``.meta`` (JSON) at the paths CacheLayout
gives. Writes are atomic, ``.spv`` before ``.meta``; the ``.meta`` names the
``.spv`` hash, so a ``.spv`` and ``.meta`` from two different writers never
pass as a pair. What a stored result is, ``entry.judge`` decides.

A slot pair is changed as one unit: a write (reading the stored results,
moving them down a slot, then ``.spv`` and ``.meta``) holds the exclusive
lock of its folder of entries (``layout.key_dir_lock``), as trim, clear and
verify do to remove one, so two builds at different header states sharing
a cache never leave one writer's ``.spv`` beside the other's ``.meta``.
Readers take no lock; one that finds a pair that does not match looks
again under the shared lock before calling it corrupt (a write was moving
it).
"""
from __future__ import annotations

import errno
import json
import os
import threading
from pathlib import Path
from typing import Any

from ..faults import FaultPlan
from .entry import EntryState, Verdict, inputs_of, is_newer, judge, parse_meta, read_file
from .files import atomic_write, open_folder_inside
from .key import FORMAT_VERSION
from ..errors import UsageError
from .layout import SLOTS, CacheLayout, claim, key_dir_lock, not_a_cache

STATS = ("hits", "misses", "rejected", "stored", "store_errors")


def _read_or_none(path: Path) -> bytes | None:
    """The bytes of ``path``, None when there is no such file (OSError else)."""
    try:
        return read_file(path)
    except FileNotFoundError:
        return None


class DiskCache:
    """The on-disk tier: ``<key>.spv`` and ``.meta`` (CacheLayout.entry), the
    newest result of a key; ``<key>.<n>.spv`` and ``.meta`` (n < SLOTS) hold
    older results of the same key made with other header contents, so a
    branch switch back to them is a hit. ``faults`` (tests only) is the
    fault plan of its writes."""

    def __init__(self, directory: Path, faults: FaultPlan | None = None) -> None:
        self.dir = Path(directory)
        self.layout = CacheLayout(self.dir)
        self.faults = faults
        self.writable = True
        self.warnings: list[str] = []
        self.stats = {k: 0 for k in STATS}
        self._lock = threading.Lock()
        self._warned_newer = False
        self._claimed = False

    def claim(self, make: bool = True) -> None:
        """Make sure the folder is a cache of ours before a build uses it:
        made and tagged when missing, adopted when ``layout.not_a_cache``
        allows (``make=False``, for a build that writes nothing: only
        checked). Raises UsageError naming it when it is some other folder."""
        why = claim(self.dir) if make else (not_a_cache(self.dir) if self.dir.exists() else None)
        self._claimed = make
        if why is not None:
            self.writable = False
            raise UsageError(f"cache folder {self.dir}: {why}",
                             hint="pass --cache-dir (or the config's cache_dir) with a folder of its own for the "
                                  "cache; a new or empty one is made a cache")

    def paths(self, key: str, slot: int = 0) -> tuple[Path, Path]:
        """The ``.spv`` and ``.meta`` of ``key``'s result in ``slot``."""
        return self.layout.entry(key, slot)

    def count(self, name: str) -> None:
        with self._lock:
            self.stats[name] += 1

    def judge(self, key: str, slot: int = 0) -> Verdict:
        """What the stored result of ``key`` in ``slot`` is (a pair that looks
        corrupt is judged again under the folder's shared lock: a writer
        may have been moving it)."""
        v = self._judge(key, slot)
        if v.state is EntryState.CORRUPT:
            with key_dir_lock(self.layout.key_dir(key), shared=True) as locked:
                if locked:
                    v = self._judge(key, slot)
        return v

    def _judge(self, key: str, slot: int) -> Verdict:
        spv_path, meta_path = self.paths(key, slot)
        try:
            meta_bytes = _read_or_none(meta_path)
        except OSError:
            return Verdict(EntryState.CORRUPT, "unreadable .meta")
        return judge(key, meta_bytes, lambda: read_file(spv_path))

    def read(self, key: str, slot: int = 0) -> tuple[bytes, dict[str, Any]] | None:
        """The intact result of ``key`` in ``slot``, or None."""
        v = self._counted(self.judge(key, slot))
        return (v.spirv, v.meta) if v.intact and v.meta is not None else None

    def read_all(self, key: str) -> list[tuple[int, tuple[bytes, dict[str, Any]]]]:
        """The intact results of ``key``, newest first, with their slots
        (the first slot that is not there ends the list)."""
        out = []
        for slot in range(SLOTS):
            v = self._counted(self.judge(key, slot))
            if v.state in (EntryState.MISSING, EntryState.INCOMPLETE):
                break
            if v.intact and v.meta is not None:
                out.append((slot, (v.spirv, v.meta)))
        return out

    def _counted(self, v: Verdict) -> Verdict:
        if v.state is EntryState.CORRUPT:
            self.count("rejected")
        elif v.state is EntryState.NEWER:
            self._warn_newer(v)
        return v

    def _warn_newer(self, v: Verdict) -> None:
        with self._lock:
            if self._warned_newer:
                return
            self._warned_newer = True
        self.warnings.append(f"cache folder {self.dir} holds entries of a newer himalaya-shaderc ({v.reason}); "
                             "they are left in place and their shaders are compiled without storing")

    def touch(self, key: str, slot: int = 0) -> None:
        """Record a use (the .meta mtime is the LRU clock of ``cache trim``)."""
        if self.writable:
            try:
                os.utime(self.paths(key, slot)[1], follow_symlinks=False)     # a planted link's target keeps its mtime
            except OSError:
                pass

    def write(self, key: str, spirv: bytes, meta: dict[str, Any]) -> None:
        """Store a result as the newest of its key. The one it replaces moves
        down a slot unless it was made from the same inputs; the oldest
        falls off. A key holding a newer tool's result is left alone."""
        if not self.writable:
            return
        if not self._claimed:
            self._claimed = True
            why = claim(self.dir)
            if why is not None:
                self.writable = False
                self.warnings.append(f"cache folder {self.dir}: {why}; building without storing results")
                return
        spv_path, meta_path = self.paths(key)
        try:
            self.dir.mkdir(parents=True, exist_ok=True)
            os.close(open_folder_inside(self.dir, spv_path.parent))     # made if missing, never through a link
            with key_dir_lock(spv_path.parent) as locked:
                if not locked:
                    raise OSError(errno.ENOTDIR, "its folder of entries cannot be locked", str(spv_path.parent))
                stored = self._stored_metas(key)
                if any(is_newer(m) for m in stored):
                    return
                if stored and self._differs(stored[0], meta):
                    self._shift_down(key)
                if spirv:
                    atomic_write(spv_path, spirv, self.faults, inside=self.dir)
                atomic_write(meta_path, json.dumps(meta, sort_keys=True, separators=(",", ":")).encode(), self.faults,
                             inside=self.dir)
            self.count("stored")
        except OSError as e:
            self.writable = False
            self.count("store_errors")
            if e.errno in (errno.ENOSPC, errno.EDQUOT):
                self.warnings.append(f"cache folder {self.dir}: its disk is full ({e.strerror}); building "
                                     "without storing results; free space, or run 'himalaya-shaderc cache trim "
                                     "--max-size SIZE' or set a smaller max_size")
            else:
                self.warnings.append(f"cache folder {self.dir} is not writable ({e.strerror}); "
                                     "building without storing results")

    def _stored_metas(self, key: str) -> list[object]:
        """The parsed ``.meta`` of each slot of ``key`` up to the first
        missing one (None for one that cannot be read or parsed)."""
        out: list[object] = []
        for slot in range(SLOTS):
            try:
                raw = _read_or_none(self.paths(key, slot)[1])
            except OSError:
                raw = b""
            if raw is None:
                break
            out.append(parse_meta(raw))
        return out

    def _shift_down(self, key: str) -> None:
        """Move each stored result of ``key`` down a slot (renames in the
        folder of entries, opened without following a link)."""
        fd = open_folder_inside(self.dir, self.layout.key_dir(key), make=False)
        try:
            for slot in range(SLOTS - 2, -1, -1):
                for src, dst in zip(self.paths(key, slot), self.paths(key, slot + 1)):
                    try:
                        os.replace(src.name, dst.name, src_dir_fd=fd, dst_dir_fd=fd)
                    except FileNotFoundError:
                        pass
        finally:
            os.close(fd)

    @staticmethod
    def _differs(old: object, meta: dict[str, Any]) -> bool:
        """Whether the newest stored result of this key came from other
        inputs (worth keeping in the next slot)."""
        return isinstance(old, dict) and old.get("format") == FORMAT_VERSION and inputs_of(old) != inputs_of(meta)
