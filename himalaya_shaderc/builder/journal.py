"""The output journal: each output a build writes is first appended, as its
manifest entry, to a journal file in the output folder, so that a build
killed before it wrote its manifest still tells the next build which
outputs it made (and the next build removes those whose shader is gone).

- One file per process that writes outputs, ``OUT/.manifest.journal.<build>-<pid>``:
  the build's parent, and each forked compile worker (one ``write`` per
  line, O_APPEND). Each holds an exclusive flock on its file while it lives,
  so another build folds only the journals of builds that are over.
- An entry is appended before its output is written, and the next build
  takes it only if the file holds the bytes it names: an output whose write
  never finished, or that someone replaced since, is not the tool's to remove.
- No fsync, as for the outputs themselves (atomic, not durable): the journal
  outlives its process (kill -9), not a power cut, which can lose the
  outputs it names too.
- ``fold``, under the manifest lock, reads the journals into the manifest
  merge; ``discard`` removes them once the manifest is written.
"""
from __future__ import annotations

import json
import os
import threading
from pathlib import Path
from typing import Any

from ..cache.files import file_digest

PREFIX = ".manifest.journal."


class Journal:
    """The journal of one build into ``out_dir`` (a real folder)."""

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = out_dir
        self.build = os.urandom(6).hex()
        self._fd: int | None = None
        self._pid = 0
        self._lock = threading.Lock()
        self.adopted: set[str] = set()      # outputs ``fold`` took from this build's own journals

    def append(self, rel: str, entry: dict[str, Any]) -> None:
        """Record that this build is writing ``rel`` (relative to OUT) with
        manifest entry ``entry``. Raises OSError."""
        line = (json.dumps([rel, entry], sort_keys=True, separators=(",", ":")) + "\n").encode()
        with self._lock:
            if self._pid != os.getpid():        # the first output, or the first of a forked worker
                self._open()
            assert self._fd is not None
            os.write(self._fd, line)

    def _open(self) -> None:
        import fcntl

        path = self.out_dir / f"{PREFIX}{self.build}-{os.getpid()}"
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_APPEND | os.O_CLOEXEC, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
        except OSError:
            pass        # a file system without locks: other builds may fold it early, which loses nothing
        self._fd, self._pid = fd, os.getpid()

    def close(self) -> None:
        """Close this process's journal file (it stays, for ``fold``)."""
        with self._lock:
            if self._fd is not None and self._pid == os.getpid():
                os.close(self._fd)
            self._fd, self._pid = None, 0

    def fold(self, made: set[str]) -> tuple[dict[str, dict[str, Any]], list[Path]]:
        """Under the manifest lock: the entries of this build's journals and
        of every journal in OUT whose build is over, except those of
        ``made`` (outputs this build has entries for), each only if its file
        holds the bytes it names; and the journal files read."""
        self.close()
        try:
            names = [n for n in os.listdir(self.out_dir) if n.startswith(PREFIX)]
        except OSError:
            return {}, []
        entries: dict[str, dict[str, Any]] = {}
        files: list[Path] = []
        own: set[str] = set()
        for name in sorted(names):
            path = self.out_dir / name
            mine = name.startswith(f"{PREFIX}{self.build}-")
            if not mine and _running(path):
                continue
            try:
                data = path.read_bytes()
            except OSError:
                continue
            files.append(path)
            for line in data.splitlines():
                try:
                    rel, entry = json.loads(line)
                except ValueError:
                    continue        # the line a killed writer left half-written
                if isinstance(rel, str) and isinstance(entry, dict) and rel not in made:
                    entries[rel] = entry
                    if mine:
                        own.add(rel)
        taken = {rel: e for rel, e in entries.items() if _holds(self.out_dir / rel, e)}
        self.adopted = own & set(taken)     # a worker wrote them, its report never came (an interrupt)
        return taken, files


def discard(files: list[Path]) -> None:
    """Remove journals whose entries the manifest now holds."""
    for path in files:
        try:
            path.unlink()
        except OSError:
            pass


def _running(path: Path) -> bool:
    """Whether the process that writes the journal ``path`` still lives (holds its lock)."""
    import fcntl

    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except OSError:
        return True         # gone, or not ours to read: leave it
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        return False
    except BlockingIOError:
        return True
    except OSError:
        return False        # no locks here: every journal counts as over
    finally:
        os.close(fd)


def _holds(path: Path, entry: dict[str, Any]) -> bool:
    """Whether ``path`` (a real file, inside OUT) holds the bytes ``entry`` names."""
    size = entry.get("size")
    try:
        if not path.is_file() or path.is_symlink() or path.stat().st_size != size:
            return False
        return file_digest(path.read_bytes()) == entry.get("xxh3")
    except OSError:
        return False
