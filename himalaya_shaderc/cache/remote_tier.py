"""The remote tier: a remote backend behind verification, counters and a
circuit breaker. Everything a backend returns is checked (entry_intact)
and, by CachedShaderCompiler, against the local sources before use.
"""
from __future__ import annotations

import json
import threading
from typing import Any

from .disk import entry_intact, inputs_of
from .layout import SLOTS
from .remote import RemoteError, RemoteStorage, pack, pack_all, unpack, unpack_all


class RemoteTier:
    """A remote backend behind verification, counters and a circuit
    breaker: the first error is one warning, then the remote is left alone
    for the rest of the run and the build goes on locally."""

    STATS = ("remote_hits", "remote_misses", "remote_errors", "remote_rejected", "remote_stored",
             "remote_bytes_in", "remote_bytes_out")

    def __init__(self, storage: RemoteStorage, read_only: bool = False) -> None:
        self.storage = storage
        self.read_only = read_only
        self.enabled = True
        self.stats = {k: 0 for k in self.STATS}
        self.warnings: list[str] = []
        self._lock = threading.Lock()
        self._seen: dict[str, list[bytes]] = {}   # key -> its packed entries, from a get that missed

    def count(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.stats[name] += n

    def _fail(self, e: Exception) -> None:
        with self._lock:
            self.stats["remote_errors"] += 1
            if self.enabled:
                self.enabled = False
                self.warnings.append(f"remote cache {self.storage.display} unusable ({e}); building locally")

    def _fetch(self, key: str) -> list[bytes] | None:
        """The packed entries stored under ``key`` (None: nothing, or an error)."""
        if not self.enabled:
            return None
        try:
            blob = self.storage.get(key)
        except RemoteError as e:
            self._fail(e)
            return None
        if blob is None:
            return None
        self.count("remote_bytes_in", len(blob))
        return unpack_all(blob) or []

    def get(self, key: str) -> list[tuple[bytes, dict[str, Any]]]:
        """The intact results stored under ``key``, newest first."""
        packed = self._fetch(key)
        with self._lock:
            self._seen[key] = packed or []      # what put() merges into, without a second round trip
        if packed is None:
            if self.enabled:
                self.count("remote_misses")
            return []
        out = []
        for blob in packed or [b""]:
            parts = unpack(blob)
            try:
                meta = json.loads(parts[0]) if parts else None
            except ValueError:
                meta = None
            if parts is None or not entry_intact(key, parts[1], meta):
                self.count("remote_rejected")
                continue
            out.append((parts[1], meta))
        return out

    def forget(self, key: str | None = None) -> None:
        """Drop what get() kept of ``key`` (it was a hit: nothing to merge),
        or of every key (a new run)."""
        with self._lock:
            if key is None:
                self._seen.clear()
            else:
                self._seen.pop(key, None)

    def put(self, key: str, spirv: bytes, meta: dict[str, Any]) -> None:
        """Store a result as the newest of its key, keeping up to SLOTS - 1
        older ones made from other inputs (one more round trip, on a miss)."""
        if self.read_only or not self.enabled:
            return
        entries = [pack(json.dumps(meta, sort_keys=True).encode(), spirv)]
        with self._lock:
            seen = self._seen.pop(key, None)
        for old in (seen if seen is not None else self._fetch(key) or []):
            parts = unpack(old)
            try:
                old_meta = json.loads(parts[0]) if parts else None
            except ValueError:
                continue
            if (parts is not None and entry_intact(key, parts[1], old_meta) and inputs_of(old_meta) != inputs_of(meta)
                    and len(entries) < SLOTS):
                entries.append(old)
        if not self.enabled:
            return
        blob = pack_all(entries)
        try:
            self.storage.put(key, blob)
        except RemoteError as e:
            self._fail(e)
            return
        self.count("remote_stored")
        self.count("remote_bytes_out", len(blob))
