"""Value types shared by the compile engines, the cache and the build."""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Iterable, Mapping

from ..options import COMPILE_KEYS, DEFAULT_PROFILE, DEFAULT_TARGET_ENV, OPTIMIZE, PROFILES, TARGET_ENVS
from ..stages import ShaderStage
from ..variant import last_wins

__all__ = ["CompileOptions", "CompileResult", "Diagnostic", "FrontEndResult", "IncludeRecord", "MAX_INCLUDE_DEPTH",
           "OPTIMIZE", "PROFILES", "TARGET_ENVS", "front_end_env"]
# The environment the GLSL front end compiles for: glslang 13.1.1 has no
# Vulkan 1.4 client, and 1.4 adds no SPIR-V version (both are SPIR-V 1.6),
# so vulkan1.4 compiles as vulkan1.3 and is then optimised and validated in
# SPIRV-Tools' Vulkan 1.4 environment.
FRONT_END_ENV = {"vulkan1.4": "vulkan1.3"}


def front_end_env(target_env: str) -> str:
    return FRONT_END_ENV.get(target_env, target_env)


MAX_INCLUDE_DEPTH = 64


@dataclasses.dataclass(frozen=True)
class CompileOptions:
    """Everything besides the source that decides the SPIR-V bytes.

    The fields besides include_roots, defines and project_dir are the rows
    of the option table (``himalaya_shaderc.options``) marked ``compile``.
    ``defines`` keep one value per name, the last given (variant.last_wins),
    so no engine sees a name twice."""

    include_roots: tuple[Path, ...] = ()
    defines: tuple[tuple[str, str | None], ...] = ()
    target_env: str = DEFAULT_TARGET_ENV
    profile: str = DEFAULT_PROFILE
    optimize: str | None = None   # None: the profile's choice
    strip: bool | None = None     # None: the profile's choice
    project_dir: Path = dataclasses.field(default_factory=Path.cwd)
    # a build's -I roots: when set, each shader's include roots are its own
    # source root then these (plan.job_options), not every SRC's root
    extra_roots: tuple[Path, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "defines", last_wins(self.defines))     # frozen: set once, here

    @property
    def effective_optimize(self) -> str:
        if self.optimize is not None:
            return self.optimize
        return "none" if self.profile == "debug" else "performance"

    @property
    def effective_strip(self) -> bool:
        if self.strip is not None:
            return self.strip
        return self.profile != "debug"

    @property
    def debug_info(self) -> bool:
        return self.profile == "debug" and not self.effective_strip

    def sorted_defines(self) -> tuple[tuple[str, str | None], ...]:
        return self.defines

    def flags(self, root: Callable[[Path], str] = str) -> dict[str, Any]:
        """The flags that decide the SPIR-V bytes, as JSON values: what the
        cache key hashes, the ``.meta`` records and the build index
        fingerprints. ``root`` writes an include root (project-relative in
        keys and ``.meta``, so a cache travels between checkouts). The
        profile's choices are resolved, so equal bytes get equal flags."""
        return {"target_env": self.target_env, "profile": self.profile, "optimize": self.effective_optimize,
                "strip": self.effective_strip, "defines": [list(d) for d in self.sorted_defines()],
                "include_roots": [root(r) for r in self.include_roots]}

    @classmethod
    def from_config(cls, cfg: Mapping[str, Any], include_roots: Iterable[Path], project_dir: Path,
                    defines: Iterable[tuple[str, str | None]] | None = None) -> "CompileOptions":
        """The options a merged config (``config.merged``) sets: every
        compile row of the option table, and its defines unless given."""
        return cls(include_roots=tuple(include_roots), defines=tuple(cfg["define"] if defines is None else defines),
                   project_dir=project_dir, **{k: cfg[k] for k in COMPILE_KEYS})


@dataclasses.dataclass
class Diagnostic:
    """One compiler message, mapped back to the original file and line."""

    file: str | None
    line: int | None
    severity: str  # "error" | "warning" | "note"
    message: str
    chain: list[str] = dataclasses.field(default_factory=list)  # "file:line" included-from
    source_line: str | None = None

    def to_json(self) -> dict[str, object]:
        return {"file": self.file, "line": self.line, "severity": self.severity,
                "message": self.message, "included_from": self.chain}

    def format(self) -> str:
        where = self.file or "<unknown>"
        if self.line is not None:
            where += f":{self.line}"
        text = f"{where}: {self.severity}: {self.message}"
        if self.source_line is not None:
            text += f"\n    {self.source_line.rstrip()}"
        for link in self.chain:
            text += f"\n  included from {link}"
        return text


@dataclasses.dataclass(frozen=True)
class IncludeRecord:
    """A file the preprocessor actually opened for a shader."""

    path: Path  # absolute, resolved


@dataclasses.dataclass
class FrontEndResult:
    """What an engine returns: unoptimised SPIR-V bytes or diagnostics."""

    spirv: bytes | None
    diagnostics: list[Diagnostic]
    includes: list[Path]          # absolute paths, in first-opened order
    probes: list[Path]            # lookups that found nothing (shadowing guard)
    # the bytes the compile was given of each include: what a cache entry records the digest of
    read: dict[Path, bytes] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass
class CompileResult:
    """The outcome of compiling one shader.

    ``spirv`` is empty on failure (Himalaya's contract: a renderer keeps its
    previous pipeline); ``diagnostics`` says why.
    """

    source: Path
    stage: ShaderStage
    spirv: bytes
    diagnostics: list[Diagnostic]
    includes: list[Path]
    probes: list[Path]
    seconds: float = 0.0
    cached: bool = False
    key: str | None = None        # the cache key, when it went through a cache
    back_end_failed: bool = False  # the optimizer or validator rejected the front end's SPIR-V
    read: dict[Path, bytes] = dataclasses.field(default_factory=dict)   # FrontEndResult.read

    @property
    def ok(self) -> bool:
        return bool(self.spirv)

    @property
    def words(self) -> list[int]:
        import array

        a = array.array("I")
        a.frombytes(self.spirv)
        return a.tolist()
