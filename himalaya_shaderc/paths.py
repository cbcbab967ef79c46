"""The path helpers, one set for the package.

A build holds every path as an absolute pathlib.Path. Sources, include
roots and the project are kept as typed (``lexical``: made absolute, a
symlink in them kept), so a SRC that is a link to a tree elsewhere names
its files through the link in diagnostics, the manifest and cache keys.
They are resolved only to judge: whether a file lies inside a folder
(an include or source escaping its roots) and whether two paths are one
file (``same_file``). The output and cache folders are resolved once,
where they enter. A path becomes a string only in a record (manifest,
index, ``.meta``), in a prefix test (folder_prefix) and, as the user
types it, in output, diagnostics and every error message (display,
display_text)."""
from __future__ import annotations

import os
import re
from pathlib import Path


def real_path(text: str, dirs: dict[str, str]) -> str:
    """os.path.realpath(text), with each folder's answer memoised in ``dirs``
    (files share folders: one realpath per folder, not per file). A file
    that is itself a link, or a path with ``.`` parts, is resolved whole."""
    if os.path.isabs(text) and "/." not in text and not os.path.islink(text):
        head, tail = os.path.split(text)
        real = dirs.get(head)
        if real is None:
            real = dirs[head] = os.path.realpath(head)
        return real.rstrip("/") + "/" + tail
    return os.path.realpath(text)


PATH_MAX, NAME_MAX = 4095, 255     # bytes in a path and in one of its names: longer ones fail every system call


def path_problem(text: str) -> str | None:
    """Why ``text`` cannot name a path (a NUL in it, or too long for the
    system calls), or None."""
    raw = os.fsencode(text)
    if b"\0" in raw:
        return "cannot contain a NUL character (\\u0000); remove it"
    if len(raw) > PATH_MAX or max(map(len, raw.split(b"/"))) > NAME_MAX:
        return f"is too long: a path holds at most {PATH_MAX} bytes, each of its names {NAME_MAX}; name a shorter one"
    return None


def lexical(path: Path | str) -> Path:
    """``path`` absolute and normalised (``.`` and ``..`` parts folded),
    its symlinks kept: the path as the user typed it."""
    return Path(os.path.abspath(path))


def same_file(a: Path | str, b: Path | str) -> bool:
    """Whether ``a`` and ``b`` are one file, reached by any path (False when either is missing)."""
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def display(path: Path | str) -> str:
    """A path as the user would type it: relative to the cwd when inside it,
    its symlinks kept."""
    text = os.fspath(path)
    if not os.path.isabs(text):
        try:
            text = os.path.abspath(text)
        except OSError:
            return str(path)
    cwd = cwd_real()
    if text.startswith(cwd) and text[len(cwd):len(cwd) + 1] == "/":
        return text[len(cwd) + 1:]
    real = real_path(text, _dir_memo)          # a path through a symlink to inside the cwd
    if real != text and real.startswith(cwd) and real[len(cwd):len(cwd) + 1] == "/":
        return real[len(cwd) + 1:]
    return text if text != cwd else "."


_cwd_memo: dict[str, str] = {}
_dir_memo: dict[str, str] = {}     # folder -> its realpath, for display()


def forget_paths() -> None:
    """Drop what display() learnt of the file system (the build server
    does, before each build it forks)."""
    _cwd_memo.clear()
    _dir_memo.clear()


def cwd_real() -> str:
    """The real cwd, once per os.getcwd() value."""
    here = os.getcwd()
    real = _cwd_memo.get(here)
    if real is None:
        real = _cwd_memo[here] = os.path.realpath(here)
    return real


def display_text(text: str) -> str:
    """``text`` (a message) with each absolute path inside the working
    folder written as the user types it: ``/w/s/a.glsl`` as ``s/a.glsl``,
    ``/w`` itself as ``.``. Messages keep absolute paths where they are
    made (a cached diagnostic is replayed from other folders); this is
    applied where they are shown."""
    cwd = cwd_real()
    if cwd == "/" or cwd not in text:
        return text
    pattern = _cwd_patterns.get(cwd)
    if pattern is None:
        # the cwd at a path's start, then "/name" or the path's end
        pattern = _cwd_patterns[cwd] = re.compile(
            r"(?<![\w./~-])" + re.escape(cwd) + r"(?:(/)(?=[^\s/])|(?![\w./~-]))")
    return pattern.sub(lambda m: "" if m.group(1) else ".", text)


_cwd_patterns: dict[str, re.Pattern[str]] = {}


def depfile_of(output: Path) -> Path:
    """The depfile beside an output (or beside the manifest): its name plus ``.d``."""
    return output.with_name(output.name + ".d")


def folder_prefix(folder: Path) -> str:
    """A real folder as a ``/``-terminated string: the test "is this path
    inside it" is then a prefix match on path strings."""
    return str(folder).rstrip("/") + "/"
