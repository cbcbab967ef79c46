"""Per-file rules: ``[tool.himalaya-shaderc.files]`` in the config.

    "src/*_pass.glsl" = { stage = "comp", target_env = "vulkan1.1", defines = { FFX_GLSL = 1 } }

Each key is a glob over the file's path relative to the config file's
folder (``*`` and ``?`` stay inside one folder, ``**/`` spans any number).
Every rule that matches a file applies, in file order; a later one wins key
by key, and their defines add up. A rule's ``stage`` makes a file a shader
(a stage-less ``.glsl`` compiled as compute) or overrides the extension's;
its ``target_env`` and ``defines`` are that file's own flags, in the cache
key but not in the output name.
"""
from __future__ import annotations

import dataclasses
import functools
import os
import re
from pathlib import Path
from typing import Any

from ..compile.types import TARGET_ENVS, CompileOptions
from ..errors import ConfigError
from ..stages import EXTENSIONS, ShaderStage
from ..variant import Defines, ordered

RULE_KEYS = ("stage", "target_env", "defines")


@dataclasses.dataclass(frozen=True)
class FileFlags:
    """What the rules say about one file."""
    stage: ShaderStage | None = None
    target_env: str | None = None
    defines: Defines = ()


_GLOB_PARTS = re.compile(r"(\*\*/|\*\*|\*|\?)")
_GLOB_RE = {"**/": "(?:.*/)?", "**": ".*", "*": "[^/]*", "?": "[^/]"}


@functools.lru_cache(maxsize=None)       # validating the config and taking its rules compile each glob once
def _glob_re(pattern: str) -> re.Pattern[str]:
    parts = _GLOB_PARTS.split(pattern)      # literal text at even indices, wildcards at odd ones
    return re.compile("".join(_GLOB_RE[p] if i % 2 else re.escape(p) for i, p in enumerate(parts)) + r"\Z")


@dataclasses.dataclass(frozen=True)
class FileRules:
    base: Path                                       # globs are relative to it
    rules: tuple[tuple[str, re.Pattern[str], FileFlags], ...] = ()

    def __bool__(self) -> bool:
        return bool(self.rules)

    def flags(self, path: Path | str) -> FileFlags:
        """The merged flags of every rule matching ``path`` (absolute)."""
        if not self.rules:
            return FileFlags()
        rel = os.path.relpath(path, self.base).replace(os.sep, "/")
        stage: ShaderStage | None = None
        env: str | None = None
        defines: dict[str, str | None] = {}
        by_folder = self._by_folder
        folders = [""] + [rel[:i + 1] for i, c in enumerate(rel) if c == "/"]
        for n in sorted(n for folder in folders for n in by_folder.get(folder, ())):
            _, rx, f = self.rules[n]
            if rx.match(rel):
                stage = f.stage or stage
                env = f.target_env or env
                defines.update(dict(f.defines))
        return FileFlags(stage, env, ordered(defines.items()))

    @functools.cached_property      # frozen, so built once (cached_property bypasses __setattr__)
    def _by_folder(self) -> dict[str, list[int]]:
        """Each rule's index, by the folder its glob names before any
        wildcard ("" when a wildcard comes first): a glob matches only paths
        that start with its literal text, so a file is tried only against
        the rules of its own folder and those above it (file order kept)."""
        out: dict[str, list[int]] = {}
        for n, (glob, _, _) in enumerate(self.rules):
            literal = _GLOB_PARTS.split(glob.removeprefix("./"), 1)[0]
            out.setdefault(literal[:literal.rfind("/") + 1], []).append(n)
        return out

    def without_defines(self, names: set[str]) -> "FileRules":
        """These rules with no define of ``names`` (those the command line sets)."""
        if not names:
            return self
        return FileRules(self.base, tuple((g, rx, dataclasses.replace(f, defines=tuple(
            d for d in f.defines if d[0] not in names))) for g, rx, f in self.rules))

    def fingerprint(self) -> list[Any]:
        return [str(self.base)] + [[g, f.stage.value if f.stage else None, f.target_env, [list(d) for d in f.defines]]
                                   for g, _, f in self.rules]


def with_flags(options: CompileOptions, flags: FileFlags | None, variant: Defines = ()) -> CompileOptions:
    """``options`` (CompileOptions) with a file's rule flags and a variant's
    defines: the one place they are combined (build, reflect, pipelines).
    A name defined twice keeps the stronger value: the variant's (a
    permutation axis or a scene's), then the file rule's, then the build's
    (a ``-D`` has already been taken out of the rules: config.merged)."""
    file_defines = flags.defines if flags else ()
    env = flags.target_env if flags else None
    if not (file_defines or env or variant):
        return options
    return dataclasses.replace(options, defines=options.defines + file_defines + variant,
                               target_env=env or options.target_env)


def parse_rules(table: dict[str, Any], base: Path, file: str | None = None, line_of: Any = None) -> FileRules:
    """Validate the ``files`` table into FileRules. Raises ConfigError naming
    the glob and key."""
    from ..config import did_you_mean
    from ..define_values import toml_define, validate_define_table

    rules = []
    for glob, rule in table.items():
        line = line_of(glob) if line_of else None
        where = f"files.'{glob}'"
        if not isinstance(rule, dict):
            raise ConfigError(f"{where} must be a table, e.g. {{ stage = \"comp\" }}", file=file, line=line)
        for k in rule:
            if k not in RULE_KEYS:
                raise ConfigError(f"{where}: unknown key '{k}'; {did_you_mean(k, RULE_KEYS)}", file=file, line=line)
        stage = rule.get("stage")
        if stage is not None and stage not in EXTENSIONS:
            raise ConfigError(f"{where}: stage must be one of {', '.join(EXTENSIONS)}", file=file, line=line)
        env = rule.get("target_env")
        if env is not None and env not in TARGET_ENVS:
            raise ConfigError(f"{where}: target_env must be one of {', '.join(TARGET_ENVS)}", file=file, line=line)
        defines = rule.get("defines", {})
        if not isinstance(defines, dict):
            raise ConfigError(f"{where}: defines must be a table, e.g. {{ FFX_GLSL = 1 }}", file=file, line=line)
        validate_define_table(defines, file, line, where=f"{where}: ")
        flags = FileFlags(ShaderStage(stage) if stage else None, env,
                          ordered((n, toml_define(v)) for n, v in defines.items()))
        rules.append((glob, _glob_re(glob.removeprefix("./")), flags))
    return FileRules(base, tuple(rules))
