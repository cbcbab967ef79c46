"""Remote cache backends: one base class, one file per backend, a factory
keyed by URL scheme with lazy imports (as ccache's storage/remote/).

An entry travels as one blob: ``HSC1`` + 4-byte little-endian length of the
``.meta`` JSON + the ``.meta`` + the ``.spv`` (empty for a cached failure),
so a get is one round trip and never half an entry. A key's value holds up
to SLOTS such entries, newest first (``pack_all``), one per header state, so
two branches sharing a remote both hit. Everything a
backend returns is verified by the caller before use (RemoteTier, in
cache/remote_tier.py).

A backend raises RemoteError for anything that goes wrong; the caller turns
the first one into a warning, counts it, and stops asking that remote for
the rest of the run: a remote that is down costs one timeout, not one per
shader.
"""
from __future__ import annotations

import abc
import importlib
import re
import struct
from urllib.parse import urlsplit

from ...options import DEFAULT_NAMESPACE

BLOB_MAGIC = b"HSC1"
BACKENDS = {"redis": "redis_backend:RedisStorage", "rediss": "redis_backend:RedisStorage",
            "file": "file_backend:FileStorage"}


class RemoteError(Exception):
    """A remote that is down, slow, refuses, or rejects the credentials."""


def redact(url: str) -> str:
    """``url`` with its credentials replaced by ``***``, split as urllib and
    redis-py split them: the authority ends at the first ``/``, ``?`` or
    ``#``, and its last ``@`` ends the credentials; a ``password`` in the
    query is hidden too."""
    scheme, sep, rest = url.partition("://")
    if not sep:
        return url
    end = min([i for i in (rest.find(c) for c in "/?#") if i >= 0], default=len(rest))
    netloc, tail = rest[:end], rest[end:]
    if "@" in netloc:
        netloc = "***@" + netloc.rpartition("@")[2]
    tail = re.sub(r"(?i)(?<=[?&])(password=)[^&#]*", r"\1***", tail)
    return f"{scheme}://{netloc}{tail}"


def pack(meta: bytes, spirv: bytes) -> bytes:
    return BLOB_MAGIC + struct.pack("<I", len(meta)) + meta + spirv


def unpack(blob: bytes) -> tuple[bytes, bytes] | None:
    """(meta, spirv) or None when the blob is not one of ours."""
    if len(blob) < 8 or blob[:4] != BLOB_MAGIC:
        return None
    (n,) = struct.unpack("<I", blob[4:8])
    if 8 + n > len(blob):
        return None
    return blob[8:8 + n], blob[8 + n:]


def pack_all(entries: list[bytes]) -> bytes:
    """Several packed entries of one key (newest first) as one value: each
    prefixed by its 4-byte little-endian length; a single entry stays a
    plain ``pack`` blob."""
    if len(entries) == 1:
        return entries[0]
    return b"".join(struct.pack("<I", len(e)) + e for e in entries)


def unpack_all(blob: bytes) -> list[bytes] | None:
    """The packed entries of a ``pack_all`` value (a single ``pack`` blob is
    a list of one), or None when it is not one of ours."""
    if blob[:4] == BLOB_MAGIC:
        return [blob]
    out, i = [], 0
    while i < len(blob):
        if i + 4 > len(blob):
            return None
        (n,) = struct.unpack("<I", blob[i:i + 4])
        if i + 4 + n > len(blob):
            return None
        out.append(blob[i + 4:i + 4 + n])
        i += 4 + n
    return out or None


class RemoteStorage(abc.ABC):
    """A shared store of cache blobs, keyed by cache key."""

    def __init__(self, url: str, namespace: str, timeout: float) -> None:
        self.url = url
        self.namespace = namespace
        self.timeout = timeout

    @property
    def display(self) -> str:
        return redact(self.url)

    def full_key(self, key: str) -> str:
        return f"{self.namespace}:v1:{key}"

    @abc.abstractmethod
    def get(self, key: str, deadline: float | None = None) -> bytes | None:
        """The blob stored under ``key``, or None. Raises RemoteError, also
        when the call is still waiting at ``deadline`` (time.monotonic), where
        the backend can cut it short."""

    @abc.abstractmethod
    def put(self, key: str, blob: bytes, deadline: float | None = None) -> None:
        """Store ``blob`` under ``key``. Raises RemoteError (``deadline`` as for get)."""

    def close(self) -> None:
        """Release connections."""


SCHEME_HINT = "use redis://[user:password@]host:port/db, rediss:// (TLS) or file:///shared/folder"


def scheme_problem(url: str) -> str | None:
    """Why no backend takes ``url`` (``URL: unknown scheme 'x'``, the URL
    redacted), or None."""
    scheme = urlsplit(url).scheme.lower()
    return None if scheme in BACKENDS else f"{redact(url)}: unknown scheme '{scheme}'"


def open_remote(url: str, namespace: str = DEFAULT_NAMESPACE, timeout: float = 1.0) -> RemoteStorage:
    """The backend for ``url``'s scheme. Raises UsageError for an unknown
    scheme or a malformed URL (with the URL redacted)."""
    from ...errors import UsageError

    why = scheme_problem(url)
    if why is not None:
        raise UsageError(f"remote {why}", hint=SCHEME_HINT)
    module, _, cls = BACKENDS[urlsplit(url).scheme.lower()].partition(":")
    mod = importlib.import_module(f"{__name__}.{module}")
    storage: RemoteStorage = getattr(mod, cls)(url, namespace, timeout)
    return storage
