"""The on-disk tier: a key's newest result and up to SLOTS - 1 older ones.

Per result ``<key>.spv`` and ``<key>.meta`` (JSON). Anything missing,
unreadable, mismatched or of a newer format is a miss. Writes are atomic,
``.spv`` before ``.meta``; the ``.meta`` names the ``.spv`` hash, so a
``.spv`` and ``.meta`` from two different writers never pass as a pair.
"""
from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Any

from ..compile.spirv_tools import is_spirv
from .files import atomic_write, file_digest
from .key import FORMAT_VERSION
from .layout import SLOTS, CacheLayout


def entry_intact(key: str, spirv: bytes, meta: Any) -> bool:
    """The entry's own consistency: format, key, and for a success the
    SPIR-V magic, size and XXH3 the ``.meta`` records."""
    if not isinstance(meta, dict) or meta.get("format") != FORMAT_VERSION or meta.get("key") != key:
        return False
    if not isinstance(meta.get("includes"), list) or not isinstance(meta.get("probes"), list):
        return False
    if meta.get("failed") is True:
        return not spirv and isinstance(meta.get("diagnostics"), list)
    return is_spirv(spirv) and meta.get("spv_xxh3") == file_digest(spirv) and meta.get("spv_size") == len(spirv)


def inputs_of(meta: dict[str, Any]) -> tuple[Any, ...]:
    """What tells two results of one key apart: the included files' paths
    and digests, and the probes."""
    return (tuple((i.get("path"), i.get("xxh3")) for i in meta.get("includes", []) if isinstance(i, dict)),
            tuple(meta.get("probes", [])))


class DiskCache:
    """The on-disk tier: ``<key>.spv`` and ``.meta`` (CacheLayout.entry), the
    newest result of a key; ``<key>.<n>.spv`` and ``.meta`` (n < SLOTS) hold
    older results of the same key made with other header contents, so a
    branch switch back to them is a hit."""

    def __init__(self, directory: Path) -> None:
        self.dir = Path(directory)
        self.layout = CacheLayout(self.dir)
        self.writable = True
        self.warnings: list[str] = []
        self.stats = {"hits": 0, "misses": 0, "rejected": 0, "stored": 0, "store_errors": 0}
        self._lock = threading.Lock()

    def paths(self, key: str, slot: int = 0) -> tuple[Path, Path]:
        """The ``.spv`` and ``.meta`` of ``key``'s result in ``slot``."""
        return self.layout.entry(key, slot)

    def count(self, name: str) -> None:
        with self._lock:
            self.stats[name] += 1

    def read(self, key: str, slot: int = 0) -> tuple[bytes, dict[str, Any]] | None:
        found = self._read(key, slot)
        return found if isinstance(found, tuple) else None

    def read_all(self, key: str) -> list[tuple[int, tuple[bytes, dict[str, Any]]]]:
        """The intact results of ``key``, newest first, with their slots
        (the first slot that is not there ends the list)."""
        out = []
        for slot in range(SLOTS):
            found = self._read(key, slot)
            if found == "missing":
                break
            if isinstance(found, tuple):
                out.append((slot, found))
        return out

    def _read(self, key: str, slot: int) -> "tuple[bytes, dict[str, Any]] | str":
        spv_path, meta_path = self.paths(key, slot)
        try:
            meta = json.loads(meta_path.read_bytes())
            failed = isinstance(meta, dict) and meta.get("failed") is True
            spirv = b"" if failed else spv_path.read_bytes()   # a cached failure has no module
        except FileNotFoundError:
            return "missing"
        except (OSError, ValueError):
            self.count("rejected")
            return "rejected"
        if not entry_intact(key, spirv, meta):
            self.count("rejected")
            return "rejected"
        return spirv, meta

    def touch(self, key: str, slot: int = 0) -> None:
        """Record a use (the .meta mtime is the LRU clock of ``cache trim``)."""
        if self.writable:
            try:
                os.utime(self.paths(key, slot)[1])
            except OSError:
                pass

    def write(self, key: str, spirv: bytes, meta: dict[str, Any]) -> None:
        """Store a result as the newest of its key. The one it replaces moves
        down a slot unless it was made from the same inputs; the oldest
        falls off."""
        if not self.writable:
            return
        spv_path, meta_path = self.paths(key)
        try:
            spv_path.parent.mkdir(parents=True, exist_ok=True)
            if self._differs(meta_path, meta):
                for slot in range(SLOTS - 2, -1, -1):
                    for src, dst in zip(self.paths(key, slot), self.paths(key, slot + 1)):
                        try:
                            os.replace(src, dst)
                        except FileNotFoundError:
                            pass
            if spirv:
                atomic_write(spv_path, spirv)
            atomic_write(meta_path, json.dumps(meta, sort_keys=True, separators=(",", ":")).encode())
            self.count("stored")
        except OSError as e:
            self.writable = False
            self.count("store_errors")
            self.warnings.append(f"cache folder {self.dir} is not writable ({e.strerror}); "
                                 "building without storing results")

    @staticmethod
    def _differs(meta_path: Path, meta: dict[str, Any]) -> bool:
        """Whether the newest stored result of this key came from other
        inputs (worth keeping in the next slot)."""
        try:
            old = json.loads(meta_path.read_bytes())
        except (OSError, ValueError):
            return False
        return isinstance(old, dict) and old.get("format") == FORMAT_VERSION and inputs_of(old) != inputs_of(meta)
