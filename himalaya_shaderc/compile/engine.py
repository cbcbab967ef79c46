"""The engine interface and the factory keyed by name (lazy imports)."""
from __future__ import annotations

import abc
import importlib
import re
from pathlib import Path
from typing import ClassVar, Sequence

from ..errors import EnvironmentError_
from ..options import ENGINES  # name -> "module:class", the factory's one table
from ..stages import ShaderStage
from .includer import VERSION_RE, FileIncluder
from .types import CompileOptions, Diagnostic, FrontEndResult

SPV_ENV = {"vulkan1.0": (1 << 22, 1 << 16),
           "vulkan1.1": ((1 << 22) | (1 << 12), (1 << 16) | (3 << 8)),
           "vulkan1.2": ((1 << 22) | (2 << 12), (1 << 16) | (5 << 8)),
           "vulkan1.3": ((1 << 22) | (3 << 12), (1 << 16) | (6 << 8))}


class Engine(abc.ABC):
    """A GLSL front end: source + includes in, unoptimised SPIR-V out."""

    name: str
    # What a build may rely on, declared by each engine:
    # in_process: it compiles in this process (a library), so forked workers
    #   run it in parallel; one that runs a program is parallel on threads.
    # sees_every_read: its includer sees every file a compile reads, so a
    #   failure's inputs are known and its diagnostics can be cached.
    in_process: ClassVar[bool] = False
    sees_every_read: ClassVar[bool] = False

    @property
    @abc.abstractmethod
    def version(self) -> str:
        """The exact version string that goes into cache keys."""

    @abc.abstractmethod
    def compile(self, source: Path, text: bytes, stage: ShaderStage, options: CompileOptions,
                includer: FileIncluder) -> FrontEndResult:
        """Compile ``text`` (already read from ``source``)."""

    def dependencies(self, source: Path, text: bytes, stage: ShaderStage, options: CompileOptions,
                     includer: FileIncluder) -> tuple[list[Path], list[Path]]:
        """The files a compile of ``text`` includes and the paths its
        include lookups try and do not find (its probes), as the compile
        would record them. This one compiles; an engine with a cheaper
        preprocess overrides it."""
        fe = self.compile(source, text, stage, options, includer)
        return fe.includes, fe.probes

    def warm(self) -> None:
        """Load what the first compile would (an in-process engine's library)."""

    def table_set(self, text: bytes) -> str | None:
        """What selects the per-process tables a compile of ``text`` builds
        on its first use (glslang's built-in symbol tables), so that a build
        can build them before it forks its workers; None where the engine
        keeps no such tables."""
        return None

    def prewarm(self, tables: str) -> None:
        """Build the tables named by ``table_set`` now, as the first compile
        of such a source would (safe on a thread: the engine locks them)."""


def load_engine(name: str) -> Engine:
    """Instantiate the engine called ``name``. Raises EnvironmentError_ when
    it cannot be loaded on this machine."""
    try:
        target = ENGINES[name]
    except KeyError:
        raise EnvironmentError_(f"unknown engine {name!r}; choose one of: {', '.join(ENGINES)}") from None
    module, _, cls = target.partition(":")
    engine: Engine = getattr(importlib.import_module(module), cls)()
    return engine


LOG_RE = re.compile(r"^(ERROR|WARNING|NOTE|INTERNAL ERROR|UNIMPLEMENTED): (?:(.+?):(\d+): )?(.*)$")
PREAMBLE = "-1"      # glslang's string number for the preamble (the defines)
INCLUDE_FAIL_RE = re.compile(r"'#include' : Could not process include directive for header name: (.*)$")
# With no #version, glslang takes GLSL ES 100 and blames that version.
DEFAULT_ES_RE = re.compile(r"^#version: ES shaders for SPIR-V require version 310")
NO_VERSION = "no #version line: GLSL for Vulkan needs one as the first line, such as #version 460"


def parse_log(log: str, name_of: "dict[str, Path] | None", top: Path,
              include_errors: "dict[tuple[Path, str], str] | None" = None,
              map_name: "object | None" = None, chain_of: "object | None" = None,
              text: bytes | None = None, defines: Sequence[tuple[str, str | None]] = ()) -> list[Diagnostic]:
    """Turn a glslang info log into Diagnostics. ``map_name`` maps the file
    name glslang printed to a real path (string numbers mean ``top``);
    ``chain_of`` maps it to its include chain. ``text``, the top-level
    source, lets a missing #version be named as such. ``defines``, the
    preamble's one ``#define`` per line in order, names the define of a
    message in the preamble, which glslang calls string -1: it is given
    to ``top``, the shader compiled with it."""
    out: list[Diagnostic] = []
    last: Diagnostic | None = None      # the message an indented line continues
    for raw in log.splitlines():
        m = LOG_RE.match(raw.strip())
        if not m:
            # glslang writes some messages on two lines, the second indented
            # (the precision warning's example statements)
            if last is not None and raw[:1].isspace() and raw.strip():
                last.message += " " + raw.strip()
            else:
                last = None
            continue
        last = None
        sev, name, line, msg = m.groups()
        msg = msg.strip()
        # glslang's closing lines repeat that an error happened: no news
        if re.match(r"^\d+ compilation errors?\.", msg) or re.match(r"^(''\s*:\s*)?compilation terminated", msg):
            continue
        path: Path | None = top
        if name == PREAMBLE:
            n = int(line) - 1 if line else -1
            what = (f"the define {define_text(defines[n])}" if 0 <= n < len(defines) else "a define")
            name, line, msg = None, None, f"in {what}: {msg}"
        if name is not None:
            if map_name is not None:
                path = map_name(name)  # type: ignore[operator]
            elif name.isdigit():
                path = top
            elif name_of is not None:
                path = name_of.get(name, Path(name))
            else:
                path = Path(name)
        fail = INCLUDE_FAIL_RE.search(msg)
        if fail and include_errors is not None and path is not None:
            better = include_errors.get((path, fail.group(1).strip()))
            if better:
                msg = better
        severity = {"WARNING": "warning", "NOTE": "note"}.get(sev, "error")
        if name is None and text is not None and DEFAULT_ES_RE.match(msg) and not VERSION_RE.search(text):
            msg, line = NO_VERSION, "1"
        d = Diagnostic(str(path) if path else None, int(line) if line else None, severity, msg)
        if chain_of is not None and name is not None and path != top:
            d.chain = chain_of(name)  # type: ignore[operator]
        out.append(d)
        last = d
    return out


def define_text(define: tuple[str, str | None]) -> str:
    """A define as ``-D`` writes it: ``NAME`` or ``NAME=VALUE``."""
    name, value = define
    return name if value is None else f"{name}={value}"
