"""The remote tier: a remote backend behind verification, counters, a
circuit breaker and a time budget. Everything a backend returns is judged
(entry.judge) and, by CachedShaderCompiler, checked against the local
sources before use.
"""
from __future__ import annotations

import json
import threading
import time
from typing import Any, Callable

from ..options import BY_KEY
from .entry import Verdict, inputs_of, judge
from .layout import SLOTS
from .remote import RemoteError, RemoteStorage, pack, pack_all, unpack, unpack_all


def _judge_blob(key: str, blob: bytes) -> Verdict | None:
    """The verdict on one packed entry (None: not one of ours). A cached
    failure travels with an empty module."""
    parts = unpack(blob)
    if parts is None:
        return None
    v = judge(key, parts[0], lambda: parts[1])
    if v.intact and v.meta is not None and v.meta.get("failed") is True and parts[1]:
        return None
    return v


class RemoteTier:
    """A remote backend behind verification, counters and a circuit
    breaker: the first error is one warning, then the remote is left alone
    for the rest of the run and the build goes on locally. ``budget`` is the
    most seconds all of a run's remote calls may take together (a slow or
    trickling server costs a build that much at most): a call still waiting
    when it runs out is cut short, and is that one error."""

    STATS = ("remote_hits", "remote_misses", "remote_errors", "remote_rejected", "remote_stored",
             "remote_bytes_in", "remote_bytes_out")

    def __init__(self, storage: RemoteStorage, read_only: bool = False, budget: float = float(BY_KEY["remote_budget"].default)) -> None:
        self.storage = storage
        self.read_only = read_only
        self.budget = budget
        self.spent = 0.0            # seconds this run's remote calls took, together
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

    def _timed(self, call: Callable[..., Any], *args: Any) -> Any:
        """``call(*args)`` on the storage, given what is left of the budget
        as its deadline; its time is spent from the budget."""
        start = time.monotonic()
        with self._lock:
            left = self.budget - self.spent
        try:
            if left <= 0:
                raise RemoteError("budget spent")
            return call(*args, deadline=start + left)
        except RemoteError:
            if time.monotonic() >= start + left:
                raise RemoteError(f"its calls took the {self.budget:g} s a build gives them "
                                  "(remote_budget)") from None
            raise
        finally:
            with self._lock:
                self.spent += time.monotonic() - start

    def _fetch(self, key: str) -> list[bytes] | None:
        """The packed entries stored under ``key`` (None: nothing, or an error)."""
        if not self.enabled:
            return None
        try:
            blob = self._timed(self.storage.get, key)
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
            v = _judge_blob(key, blob)
            if v is None or not v.intact or v.meta is None:
                self.count("remote_rejected")
                continue
            out.append((v.spirv, v.meta))
        return out

    def forget(self, key: str | None = None) -> None:
        """Drop what get() kept of ``key`` (it was a hit: nothing to merge),
        or of every key (a new run, whose budget starts afresh)."""
        with self._lock:
            if key is None:
                self._seen.clear()
                self.spent = 0.0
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
            v = _judge_blob(key, old)
            if (v is not None and v.intact and v.meta is not None and inputs_of(v.meta) != inputs_of(meta)
                    and len(entries) < SLOTS):
                entries.append(old)
        if not self.enabled:
            return
        blob = pack_all(entries)
        try:
            self._timed(self.storage.put, key, blob)
        except RemoteError as e:
            self._fail(e)
            return
        self.count("remote_stored")
        self.count("remote_bytes_out", len(blob))
