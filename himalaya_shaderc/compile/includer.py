"""FileIncluder: Himalaya's include semantics, shared by every engine.

``#include "x"`` looks in the requesting file's folder first, then in each
include root; ``#include <x>`` looks in the include roots only. Anything
that resolves outside the allowed roots is refused. Every lookup that found
nothing is recorded as a *probe*, so that a file created later in the
search order (a shadowing header) invalidates the cache.
"""
from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

INCLUDE_RE = re.compile(rb'^[ \t]*#[ \t]*include[ \t]*([<"])([^>"\r\n]*)[>"]', re.M)
VERSION_RE = re.compile(rb"^[ \t]*#[ \t]*version\b[^\r\n]*(\r?\n|$)", re.M)
INCLUDE_EXT = b"GL_GOOGLE_include_directive"


class SourceError(Exception):
    """A source or header that cannot be read as GLSL text."""

    def __init__(self, message: str, line: int | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.line = line


def read_source(path: Path, *, is_header: bool = False) -> bytes:
    """Read a GLSL file as UTF-8 bytes without BOM. Raises SourceError for
    unreadable, non-UTF-8 or (for shaders) empty files."""
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise SourceError("file not found") from None
    except IsADirectoryError:
        raise SourceError("is a folder, not a file") from None
    except PermissionError:
        raise SourceError("permission denied: cannot read the file") from None
    except OSError as e:
        raise SourceError(f"cannot read the file: {e.strerror}") from e
    if data.startswith(b"\xef\xbb\xbf"):
        data = data[3:]
    try:
        data.decode("utf-8")
    except UnicodeDecodeError as e:
        line = data.count(b"\n", 0, e.start) + 1
        raise SourceError(f"not UTF-8 text (invalid byte 0x{data[e.start]:02x} at offset "
                          f"{e.start}); save the file as UTF-8", line) from None
    if b"\x00" in data:
        line = data.count(b"\n", 0, data.index(b"\x00")) + 1
        raise SourceError("contains a NUL byte: this is a binary file, not GLSL", line)
    if not is_header and not data.strip():
        raise SourceError("empty file: a shader needs at least '#version' and 'void main()'", 1)
    return data


def prepare_top_level(data: bytes) -> bytes:
    """Enable GL_GOOGLE_include_directive the way glslc does, keeping every
    line number: the extension goes right after ``#version``, followed by a
    ``#line`` that restores the numbering. Sources without ``#include`` are
    passed through byte for byte."""
    if b"#include" not in data and b"# include" not in data:
        return data
    if INCLUDE_EXT in data:
        return data
    m = VERSION_RE.search(data)
    if m is None:
        return b"#extension GL_GOOGLE_include_directive : enable\n#line 1\n" + data
    end = m.end()
    version_line = data.count(b"\n", 0, m.start()) + 1
    injected = (b"" if m.group(1) else b"\n") + b"#extension GL_GOOGLE_include_directive : enable\n" \
        + b"#line " + str(version_line + 1).encode() + b"\n"
    return data[:end] + injected + data[end:]


@dataclasses.dataclass
class Resolution:
    path: Path | None
    probes: list[Path]
    error: str | None = None
    warning: str | None = None    # the name was read, but not as every compiler reads it


class FileIncluder:
    """Resolves include names to files inside the include roots."""

    def __init__(self, roots: list[Path] | tuple[Path, ...], allowed: list[Path] | tuple[Path, ...] = ()) -> None:
        # as typed (a root that is a symlink kept), so includes are named through it;
        # real paths only judge whether a file lies inside the roots
        self.roots = [Path(os.path.abspath(r)) for r in roots]
        extra = [Path(os.path.abspath(a)) for a in allowed]
        self.allowed = self.roots + [a for a in extra if a not in self.roots]
        self._real: dict[Path, str] = {}

    def inside_roots(self, path: Path, real: bool = False) -> bool:
        """Whether ``path`` lies in an allowed root: as typed, or with
        ``real`` (``path`` a real path) in a root's real folder."""
        s = str(path)
        for root in self.allowed:
            r = str(root)
            if real:
                r = self._real.get(root) or self._real.setdefault(root, os.path.realpath(r))
            if s == r or s.startswith(r.rstrip(os.sep) + os.sep):
                return True
        return False

    def resolve(self, header: str, includer: Path | None, system: bool) -> Resolution:
        """Find ``header`` as requested by ``includer`` (None for a string
        with no file). Returns the absolute path, or None with an error
        message; ``probes`` lists the candidates that did not exist. The
        path is as the includer and the roots spell it (a symlink in them
        kept); it must lie inside the roots both so and resolved.
        A backslash is read as "/", as glslangValidator reads it, with a
        ``warning``: glslc reads it as part of a name."""
        if "\\" not in header:
            return self._resolve(header, includer, system)
        portable = header.replace("\\", "/")
        res = self._resolve(portable, includer, system)
        res.warning = (f'include "{header}": a backslash as a path separator is not portable (glslc reads it as '
                       f'part of the file name); write "{portable}"')
        return res

    def _resolve(self, header: str, includer: Path | None, system: bool) -> Resolution:
        probes: list[Path] = []
        if not header:
            return Resolution(None, probes, "empty include name")
        if os.path.isabs(header):
            return Resolution(None, probes, f'absolute include path "{header}" is refused: '
                              "write it relative to the including file or an include root")
        candidates: list[Path] = []
        if not system and includer is not None:
            candidates.append(includer.parent / header)
        candidates += [root / header for root in self.roots]
        seen: set[Path] = set()
        for cand in candidates:
            lexical = Path(os.path.normpath(cand))
            if lexical in seen:
                continue            # the includer's folder is also a root: one lookup, one probe
            seen.add(lexical)
            real = Path(os.path.realpath(lexical))
            if not real.is_file():
                probes.append(lexical)    # not there: the search goes on, as glslc's does
                continue
            if self.inside_roots(lexical) and self.inside_roots(real, real=True):
                return Resolution(lexical, probes)
            return Resolution(None, probes, f'include "{header}" resolves to {real}, outside '
                              f"the include roots ({', '.join(map(str, self.allowed))}); "
                              f"move the file under a root, or add its folder with -I {real.parent}")
        looked = ", ".join(dict.fromkeys(str(p.parent) for p in probes)) or "nowhere"
        kind = "<...>" if system else '"..."'
        return Resolution(None, probes, f'cannot find include "{header}" ({kind}; looked in {looked}); '
                          "fix the name or add the folder with -I")


def cycle_message(chain: list[str], shader: bool = False) -> str:
    """The error of an include cycle: ``chain`` names the files from the one
    entered again back to it. A ``shader`` (the file compiled) that includes
    itself is a cycle even with a guard: its ``#version`` would come twice."""
    if shader:
        return (f"include cycle: {' -> '.join(chain)}; a shader cannot include itself, even with a guard (its "
                "#version would come twice); move what it shares into a header")
    return (f"include cycle without an include guard: {' -> '.join(chain)}; add #ifndef/#define guards or "
            "remove the cycle")


def include_line(text: bytes, header: str) -> int | None:
    """The 1-based line of the first ``#include`` naming ``header``."""
    for m in INCLUDE_RE.finditer(text):
        if m.group(2).decode("utf-8", "replace") == header:
            return text.count(b"\n", 0, m.start()) + 1
    return None
