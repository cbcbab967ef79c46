"""The remote tier: a remote backend behind verification, counters, a
circuit breaker and a time budget. Everything a backend returns is judged (entry.judge),
its signature checked when a key is configured, and, by
CachedShaderCompiler, checked against the local sources, a local
preprocess and the validator before use. docs/cache.md ("The trust model")
says what this stops and what it cannot.

Two counters tell a miss apart: ``remote_stale`` (an honest result made
from other inputs, such as another branch's headers) and
``remote_rejected`` (an entry that is damaged, unsigned, wrongly signed or
that lies about its inputs), which also gives one warning a run.
"""
from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any, Callable

from ..options import BY_KEY
from .entry import SIGNATURE, Ed25519Verifier, HmacKey, Verdict, inputs_of, judge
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


MIN_SECRET_BYTES = 16


def read_secret(path: Path) -> bytes:
    """The signing secret in ``path`` (its bytes, less surrounding
    whitespace). Raises UsageError naming the file when it cannot be read
    or is too short to be a secret."""
    from ..errors import UsageError

    try:
        secret = path.read_bytes().strip()
    except OSError as e:
        raise UsageError(f"remote_key_file {path}: cannot be read ({e.strerror})",
                         hint="name a file that holds the remote cache's secret, or unset remote_key_file") from None
    if len(secret) < MIN_SECRET_BYTES:
        raise UsageError(f"remote_key_file {path}: holds {len(secret)} bytes; a secret needs at least "
                         f"{MIN_SECRET_BYTES}", hint="write a random secret into it: "
                                                     "python3 -c 'import secrets; print(secrets.token_hex(32))'")
    return secret


Trust = HmacKey | Ed25519Verifier      # what signs (if it can) and verifies remote entries


def _key_bytes(option: str, path: Path, private: bool) -> bytes:
    """The raw 32 bytes of the Ed25519 key in ``path``: PEM, or the raw key itself."""
    from ..errors import UsageError

    what = "private" if private else "public"
    try:
        data = path.read_bytes()
    except OSError as e:
        raise UsageError(f"{option} {path}: cannot be read ({e.strerror})",
                         hint=f"name a file that holds the remote cache's Ed25519 {what} key, or unset {option}") \
            from None
    if len(data) == 32:
        return data
    from cryptography.hazmat.primitives import serialization as ser
    from cryptography.hazmat.primitives.asymmetric import ed25519

    try:
        if private:
            key = ser.load_pem_private_key(data, password=None)
            if isinstance(key, ed25519.Ed25519PrivateKey):
                return key.private_bytes(ser.Encoding.Raw, ser.PrivateFormat.Raw, ser.NoEncryption())
        else:
            pub = ser.load_pem_public_key(data)
            if isinstance(pub, ed25519.Ed25519PublicKey):
                return pub.public_bytes(ser.Encoding.Raw, ser.PublicFormat.Raw)
    except (ValueError, TypeError):
        pass
    raise UsageError(f"{option} {path}: not an Ed25519 {what} key (an unencrypted PEM file, or its 32 raw bytes)",
                     hint="make a key pair as docs/cache.md, \"The trust model\", shows")


def read_trust(keys: dict[str, Path]) -> Trust | None:
    """What signs and verifies remote entries, from the key files that are
    set (options.REMOTE_KEY_OPTIONS -> path); None without one. Raises
    UsageError naming the options when more than one is set, and the file
    when it holds no key."""
    from ..errors import UsageError

    if len(keys) > 1:
        raise UsageError(f"{' and '.join(sorted(keys))} are both set; a remote cache takes at most one key",
                         hint="use remote_key_file (a shared secret) alone, or remote_signing_key_file on writers "
                              "and remote_verify_key_file on readers that must not sign")
    if "remote_key_file" in keys:
        return HmacKey(read_secret(keys["remote_key_file"]))
    if "remote_signing_key_file" in keys:
        from .entry import Ed25519Signer

        return Ed25519Signer(_key_bytes("remote_signing_key_file", keys["remote_signing_key_file"], True))
    if "remote_verify_key_file" in keys:
        return Ed25519Verifier(_key_bytes("remote_verify_key_file", keys["remote_verify_key_file"], False))
    return None


class RemoteTier:
    """A remote backend behind verification, counters and a circuit
    breaker: the first error is one warning, then the remote is left alone
    for the rest of the run and the build goes on locally. ``budget`` is the
    most seconds all of a run's remote calls may take together (a slow or
    trickling server costs a build that much at most): a call still waiting
    when it runs out is cut short, and is that one error. With a ``trust``
    it accepts only entries signed with its key, and signs what it stores;
    with only an Ed25519 public key it cannot sign, so it never stores. Failures are neither stored nor accepted: a failure compiles
    quickly, and a forged one would show anyone's text as a diagnostic."""

    STATS = ("remote_hits", "remote_misses", "remote_errors", "remote_rejected", "remote_stale", "remote_stored",
             "remote_bytes_in", "remote_bytes_out")

    def __init__(self, storage: RemoteStorage, read_only: bool = False,
                 budget: float = float(BY_KEY["remote_budget"].default), trust: Trust | None = None) -> None:
        self.storage = storage
        # a verify-only reader is read-only by construction; asked to write, it says so once a run
        self.unsigned_writes = not read_only and trust is not None and not trust.can_sign
        self.read_only = read_only or self.unsigned_writes
        self.not_stored = 0         # results a verify-only reader asked to write did not store, this run
        self.budget = budget
        self.spent = 0.0            # seconds this run's remote calls took, together
        self.trust = trust
        self.enabled = True
        self.stats = {k: 0 for k in self.STATS}
        self.warnings: list[str] = []
        self.rejected: dict[str, int] = {}        # why entries were rejected this run -> how many
        self._lock = threading.Lock()
        self._seen: dict[str, list[bytes]] = {}   # key -> its packed entries, from a get that missed

    def new_run(self) -> None:
        """Start a run: counters at zero, nothing kept of earlier lookups, the budget afresh."""
        with self._lock:
            self.stats = dict.fromkeys(self.STATS, 0)
            self.rejected.clear()
            self.not_stored = 0
        self.forget()

    def reject(self, reason: str) -> None:
        """Count an entry that did not check out, and why."""
        with self._lock:
            self.stats["remote_rejected"] += 1
            self.rejected[reason] = self.rejected.get(reason, 0) + 1

    def rejection_warnings(self) -> list[str]:
        """The run's one warning about rejected entries and, for a verify-only
        reader that was asked to write, what it did not store (none when neither)."""
        out = []
        with self._lock:
            n = sum(self.rejected.values())
            why = ", ".join(f"{c} {r}" for r, c in sorted(self.rejected.items()))
            not_stored = self.not_stored
        read_only = ("this reader has only remote_verify_key_file (a public key), which cannot sign, so it is "
                     "read-only by construction and stored none of its results; set remote_read_only = true to "
                     "say so, or give a writer remote_signing_key_file")
        if n:
            option = "remote_key_file" if isinstance(self.trust, HmacKey) else "remote_signing_key_file"
            hint = f"; do all writers have {option}?" if "unsigned" in self.rejected else ""
            tail = f"; {read_only}" if not_stored else ""
            out.append(f"remote cache {self.storage.display}: rejected {n} entr{'y' if n == 1 else 'ies'} that did "
                       f"not check out ({why}) and compiled locally{hint}{tail}")
        elif not_stored:
            out.append(f"remote cache {self.storage.display}: {read_only}")
        return out

    def _trusted(self, key: str, blob: bytes) -> tuple[bytes, dict[str, Any]] | str:
        """The module and ``.meta`` of one packed entry, or why it is rejected."""
        v = _judge_blob(key, blob)
        if v is None:
            return "not an entry of ours"
        if not v.intact or v.meta is None:
            return v.reason or "unreadable"
        if v.meta.get("failed") is True:
            return "a cached failure"
        if self.trust is not None:
            problem = self.trust.problem(key, v.meta, v.spirv)
            if problem is not None:
                return problem
        return v.spirv, {k: val for k, val in v.meta.items() if k != SIGNATURE}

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
            got = self._trusted(key, blob)
            if isinstance(got, str):
                self.reject(got)
            else:
                out.append(got)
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
        if self.unsigned_writes and self.enabled and meta.get("failed") is not True:
            with self._lock:
                self.not_stored += 1
        if self.read_only or not self.enabled or meta.get("failed") is True:
            return
        if self.trust is not None:
            meta = meta | {SIGNATURE: self.trust.sign(key, meta, spirv)}
        entries = [pack(json.dumps(meta, sort_keys=True).encode(), spirv)]
        with self._lock:
            seen = self._seen.pop(key, None)
        for old in (seen if seen is not None else self._fetch(key) or []):
            got = self._trusted(key, old)       # never pass on an entry this reader would reject
            if not isinstance(got, str) and inputs_of(got[1]) != inputs_of(meta) and len(entries) < SLOTS:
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
