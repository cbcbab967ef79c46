"""Outputs: atomic, only-when-changed writes, the manifest, depfiles, and
removal of outputs whose shader is gone."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from ..cache.files import atomic_write, file_digest, is_temp_name
from ..paths import depfile_of, folder_prefix

MANIFEST = "manifest.json"
MANIFEST_FORMAT = 1


def load_manifest(out_dir: Path) -> tuple[dict[str, Any], str | None]:
    """The manifest of ``out_dir`` (empty when there is none) and, when the
    file is there but cannot be used, why."""
    empty: dict[str, Any] = {"format": MANIFEST_FORMAT, "outputs": {}}
    try:
        data = json.loads((out_dir / MANIFEST).read_bytes())
    except FileNotFoundError:
        return empty, None
    except OSError as e:
        return empty, e.strerror or str(e)
    except ValueError:
        return empty, "not JSON"
    if isinstance(data, dict) and isinstance(data.get("outputs"), dict):
        return data, None
    return empty, 'not a manifest: no "outputs" table'


def read_manifest(out_dir: Path) -> dict[str, Any]:
    """The manifest of ``out_dir``; empty when there is none or it cannot be used."""
    return load_manifest(out_dir)[0]


def needs_write(path: Path, data: bytes) -> bool:
    try:
        if path.stat().st_size != len(data):
            return True
        return path.read_bytes() != data
    except OSError:
        return True


def write_if_changed(path: Path, data: bytes) -> bool:
    """Replace ``path`` atomically when its bytes differ. True if written."""
    if not needs_write(path, data):
        return False
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        atomic_write(path, data)
    except FileNotFoundError:
        # another build into this folder removed the folder as it emptied (remove_stale): make it again
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write(path, data)
    return True


# What both make and ninja (1.11) read back exactly from a depfile: these
# characters as they are, ' ', '#' and ':' after a backslash, '$' doubled.
# ninja keeps the backslash of '\\*', '\\[' or '\\\\' and ends a name at
# ', ; or &, and make expands * ? [ as wildcards, so no escaping serves both:
# such a name gets no depfile (a warning), never a wrong one.
DEPFILE_SAFE = set("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789+,/_.~(){}%=@!-")


def escape_make(path: str) -> str:
    """Escape one path for a make/ninja depfile. Raises ValueError for a
    character neither tool reads back (see DEPFILE_SAFE)."""
    out = []
    for ch in path:
        if ch in DEPFILE_SAFE or ord(ch) >= 0x80:
            out.append(ch)
        elif ch in " #:":
            out.append("\\" + ch)
        elif ch == "$":
            out.append("$$")
        else:
            raise ValueError(f"make and ninja cannot both read {path!r} from a depfile (it holds {ch!r})")
    return "".join(out)


def depfile_text(target: str | list[str], deps: list[str]) -> str:
    """A make/ninja depfile for one target (or several), then an empty rule
    per prerequisite, as gcc -MP writes them: make treats a prerequisite
    that was deleted or renamed as changed instead of stopping with "No
    rule to make target"; ninja skips them. Raises ValueError for a name
    that no depfile can hold for both tools."""
    targets = [target] if isinstance(target, str) else target
    names = [escape_make(d) for d in deps]
    return (" ".join(escape_make(t) for t in targets) + ": " + " \\\n  ".join(names) + "\n"
            + "".join(f"{n}:\n" for n in names))


def tree_deps(sources: list[tuple[Path, Path]], includes: list[Path], probes: list[Path],
              extra: list[Path]) -> list[Path]:
    """The prerequisites of a whole build, for ``OUT/manifest.json.d``:
    every (source, its root), every folder from a source up to its root (a
    shader added there changes the folder), every include, each probe as its
    nearest existing folder (a file that does not exist cannot be a
    prerequisite; creating it changes that folder), and ``extra`` (config
    files). Sorted, each once."""
    out: set[Path] = set(extra) | set(includes)
    for src, root in sources:
        out.add(src)
        d = src.parent
        while True:
            out.add(d)
            if d == root or d == d.parent or root not in d.parents:
                break
            d = d.parent
    for d in {p.parent for p in probes}:
        while d not in out and not d.is_dir() and d != d.parent:
            d = d.parent
        out.add(d)
    return sorted(out)


TMP_DEBRIS_AGE_S = 60


def remove_debris(out_dir: Path, dirs: set[Path]) -> int:
    """Remove temp files of our atomic writes (``files.temp_path``'s names,
    nothing else) older than a minute from ``dirs``: left by a build that
    was killed. A younger one may belong to a build running now."""
    import time

    removed = 0
    now = time.time()
    for d in dirs:
        try:
            entries = list(os.scandir(d))
        except OSError:
            continue
        for e in entries:
            if is_temp_name(e.name) and e.is_file(follow_symlinks=False):
                try:
                    if now - e.stat(follow_symlinks=False).st_mtime > TMP_DEBRIS_AGE_S:
                        os.unlink(e.path)
                        removed += 1
                except OSError:
                    pass
    return removed


_sorted_json = json.JSONEncoder(sort_keys=True).encode   # json.dumps(sort_keys=True) builds an encoder per call


def manifest_bytes(outputs: dict[str, dict[str, Any]]) -> bytes:
    """The manifest: JSON, one output per line, sorted (by json's C encoder)."""
    enc = _sorted_json
    lines = [f" {json.dumps(rel)}: {enc(entry)}" for rel, entry in sorted(outputs.items())]
    body = "{\n" + ",\n".join(lines) + "\n }" if lines else "{}"
    return f'{{"format": {MANIFEST_FORMAT}, "outputs": {body}}}\n'.encode()


def remove_stale(out_dir: Path, old: dict[str, Any], keep: set[str], check: bool) -> list[str]:
    """Remove outputs (and their depfiles) that the previous manifest listed
    and this build no longer produces, from ``out_dir`` (real), then each
    folder under ``out_dir`` that this left empty (a renamed source folder
    leaves no empty output folder). Only files the manifest names, and
    folders with nothing left in them, are ever removed."""
    removed = []
    emptied: set[Path] = set()
    inside = folder_prefix(out_dir)
    for rel in sorted(set(old) - keep):
        target = (out_dir / rel).resolve()     # a name from the manifest may hold ".." or pass a link
        if not str(target).startswith(inside):
            continue  # a hostile manifest cannot make us delete outside OUT
        removed.append(rel)
        if check:
            continue
        for p in (target, depfile_of(target)):
            try:
                p.unlink()
            except FileNotFoundError:
                pass
        emptied.add(target.parent)
    _remove_empty_folders(out_dir, emptied)
    return removed


def _remove_empty_folders(out_dir: Path, folders: set[Path]) -> None:
    """rmdir each of ``folders`` and its parents below ``out_dir`` while
    they are empty, deepest first (as git does when a checkout empties one)."""
    for d in sorted(folders, key=lambda f: len(f.parts), reverse=True):
        while d != out_dir and out_dir in d.parents:
            try:
                d.rmdir()
            except OSError:         # not empty (a user's file, another output), or gone
                break
            d = d.parent


__all__ = ["load_manifest", "read_manifest", "write_if_changed", "needs_write", "depfile_text", "tree_deps", "manifest_bytes",
           "remove_stale", "file_digest", "MANIFEST"]
