"""The in-process glslang engine's include callbacks: the state of one
compile that they see (what was read, from where, and the messages about
it), through FileIncluder."""
from __future__ import annotations

from pathlib import Path
from typing import Any

from .includer import FileIncluder, SourceError, cycle_message, include_line, read_source
from .types import MAX_INCLUDE_DEPTH, CompileOptions, Diagnostic


class IncludeContext:
    """Per-compile state seen by the include callbacks."""

    def __init__(self, ffi: Any, includer: FileIncluder, top: Path, options: CompileOptions,
                 unique: bool = False) -> None:
        self.ffi = ffi
        self.includer = includer
        self.top = top
        self.names: dict[str, Path] = {}      # header_name given to glslang -> real path
        self.includes: list[Path] = []
        self.seen: set[Path] = set()
        self.probes: list[Path] = []
        self.errors: dict[tuple[Path, str], str] = {}
        self.fatal: list[Diagnostic] = []
        self.warnings: list[Diagnostic] = []   # the includer's, about names it read
        self.stack: list[Path] = [top]        # stack[d] = file at include depth d
        self.origin: dict[str, tuple[str, str]] = {}   # inclusion name -> (includer's name, '' for top; header)
        self.origins_of: dict[Path, set[tuple[str, str]]] = {}
        self.unique = unique
        self.texts: dict[Path, bytes] = {}
        self.live: dict[int, tuple[Any, ...]] = {}
        self.project_dir = options.project_dir
        self.failed_local: tuple[Any, Any, int] | None = None

    def name_for(self, path: Path) -> str:
        try:
            return path.relative_to(self.project_dir).as_posix()
        except ValueError:
            return str(path)

    def include(self, header_c: Any, includer_c: Any, depth: int, system: bool) -> Any:
        # glslang retries a failed quoted include as a system include; our
        # quoted lookup already searched the roots, so keep its verdict.
        attempt = (header_c, includer_c, depth)
        if system and attempt == self.failed_local:
            return self.ffi.NULL
        self.failed_local = None
        try:
            result = self._include(header_c, includer_c, depth, system)
            if result == self.ffi.NULL and not system:
                self.failed_local = attempt
            return result
        except Exception as e:  # never let a Python error unwind through C
            self.fatal.append(Diagnostic(str(self.top), None, "error", f"internal include error: {e!r}"))
            return self.ffi.NULL

    def _include(self, header_c: Any, includer_c: Any, depth: int, system: bool) -> Any:
        ffi = self.ffi
        header = ffi.string(header_c).decode("utf-8", "replace")
        includer_name = ffi.string(includer_c).decode("utf-8", "replace") if includer_c != ffi.NULL else ""
        includer = self.names.get(includer_name, self.top) if includer_name else self.top
        del self.stack[depth:]
        if not self.stack:
            self.stack.append(self.top)
        if depth > MAX_INCLUDE_DEPTH:
            res = self.includer.resolve(header, includer, system)
            chain = self.stack + ([res.path] if res.path else [])
            names = [self.name_for(p) for p in chain]
            if res.path is not None and res.path in self.stack:
                first = len(self.stack) - 1 - self.stack[::-1].index(res.path)
                msg = cycle_message([self.name_for(p) for p in self.stack[first:] + [res.path]])
            else:
                msg = f"include depth over {MAX_INCLUDE_DEPTH}: " + " -> ".join(names)
            self.errors[(includer, header)] = msg
            return ffi.NULL
        res = self.includer.resolve(header, includer, system)
        self.probes.extend(res.probes)
        if res.warning:
            self.warnings.append(Diagnostic(str(includer), include_line(self.text_of(includer), header), "warning",
                                            res.warning))
        if res.path is not None and res.path == self.top:
            self.errors[(includer, header)] = cycle_message([self.name_for(p) for p in self.stack + [res.path]],
                                                            shader=True)
            return ffi.NULL
        if res.path is not None and self.stack.count(res.path) >= 2:
            # A file re-entered while it is open is fine once (its include
            # guard empties the second copy); a third entry means no guard
            # stopped it. Cut it here: left to the depth limit, a file that
            # includes itself twice expands 2^64 times.
            first = len(self.stack) - 1 - self.stack[::-1].index(res.path)    # the cycle once, not twice
            self.errors[(includer, header)] = cycle_message([self.name_for(p) for p in self.stack[first:] + [res.path]])
            return ffi.NULL
        if res.path is None:
            self.errors[(includer, header)] = res.error or f'cannot find include "{header}"'
            return ffi.NULL
        path = res.path
        try:
            data = self.texts.get(path)
            if data is None:
                data = read_source(path, is_header=True)
                self.texts[path] = data
        except SourceError as e:
            self.errors[(includer, header)] = f'include "{header}" ({self.name_for(path)}): {e.message}'
            return ffi.NULL
        if path not in self.seen:
            self.seen.add(path)
            self.includes.append(path)
        self.stack.append(path)
        name = self._inclusion_name(path, includer_name, header)
        self.names[name] = path
        result = ffi.new("glsl_include_result_t*")
        name_c = ffi.new("char[]", name.encode("utf-8", "surrogateescape"))
        data_c = ffi.new("char[]", data)
        result.header_name = name_c
        result.header_data = data_c
        result.header_length = len(data)
        self.live[int(ffi.cast("uintptr_t", result))] = (result, name_c, data_c)
        return result

    def release(self, result: Any) -> None:
        self.live.pop(int(self.ffi.cast("uintptr_t", result)), None)

    def _inclusion_name(self, path: Path, includer_name: str, header: str) -> str:
        """The name glslang reports for this inclusion of ``path``. Its
        messages name files only; with ``unique`` an inclusion from another
        place gets a name of its own, the same path spelt with an extra
        ``./`` (``common/./x.glsl``), so each message finds its own chain.
        (Only for a second compile that reports messages: glslang writes
        every name into debug info.)"""
        base = self.name_for(path)
        origin = (includer_name if includer_name in self.names else "", header)
        self.origins_of.setdefault(path, set()).add(origin)
        if not self.unique:
            self.origin.setdefault(base, origin)
            return base
        head, sep, tail = base.rpartition("/")
        for extra in range(MAX_INCLUDE_DEPTH * 4):
            name = f"{head}{sep}{'./' * extra}{tail}"
            known = self.origin.setdefault(name, origin)
            if known == origin:
                return name
        return base

    def text_of(self, path: Path) -> bytes:
        """The text of an includer: as handed to glslang, or else as on disk now."""
        if path in self.texts:
            return self.texts[path]
        try:
            return path.read_bytes()
        except OSError:
            return b""

    def chain_of(self, name: str) -> list[str]:
        """'file:line' links from the inclusion glslang named ``name`` up to
        the top-level shader."""
        links: list[str] = []
        seen: set[str] = set()
        while name in self.origin and name not in seen:
            seen.add(name)
            parent_name, header = self.origin[name]
            parent = self.names.get(parent_name, self.top) if parent_name else self.top
            line = include_line(self.text_of(parent), header)
            links.append(f"{parent}:{line}" if line else str(parent))
            if not parent_name:
                break
            name = parent_name
        return links
