"""A shared folder (NFS, a CI cache mount): ``file:///path``. Also the
test double of the remote layer."""
from __future__ import annotations

from pathlib import Path
from urllib.parse import unquote, urlsplit

from ..files import atomic_write
from . import RemoteError, RemoteStorage


class FileStorage(RemoteStorage):
    def __init__(self, url: str, namespace: str, timeout: float) -> None:
        super().__init__(url, namespace, timeout)
        parts = urlsplit(url)
        if parts.netloc not in ("", "localhost"):
            raise RemoteError(f"file:// URLs name a local folder, not host '{parts.netloc}'")
        self.root = Path(unquote(parts.path)) / namespace

    def _path(self, key: str) -> Path:
        return self.root / key[:2] / f"{key}.blob"

    def get(self, key: str, deadline: float | None = None) -> bytes | None:
        try:
            return self._path(key).read_bytes()
        except FileNotFoundError:
            return None
        except OSError as e:
            raise RemoteError(f"cannot read {self._path(key)}: {e.strerror}") from None

    def put(self, key: str, blob: bytes, deadline: float | None = None) -> None:
        p = self._path(key)
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(p, blob)
        except OSError as e:
            raise RemoteError(f"cannot write {p}: {e.strerror}") from None
