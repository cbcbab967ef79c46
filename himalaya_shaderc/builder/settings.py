"""What one build is asked to do: the sources, the output and cache folders,
the compile options and how outputs, depfiles and the report are made."""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from ..compile.types import CompileOptions
from ..options import BY_KEY, DEFAULT_ENGINE, DEFAULT_NAMESPACE, DEFAULT_OUTPUT_NAMES
from ..paths import display
from ..stages import ShaderStage
from .rules import FileRules


@dataclasses.dataclass
class BuildSettings:
    sources: list[Path]
    out_dir: Path
    cache_dir: Path
    options: CompileOptions
    engine: str = DEFAULT_ENGINE
    jobs: int = os.cpu_count() or 1
    keep_going: bool = True
    check: bool = False
    depfile: bool = False
    scene: Path | None = None
    permutations: dict[str, dict[str, list[str]]] = dataclasses.field(default_factory=dict)
    max_variants: int = BY_KEY["max_variants"].default   # the most jobs the permutations may make
    compile_timeout: float | None = None  # seconds one compile may take in a worker process (None: no limit)
    compile_memory: int | None = None     # bytes of address space a worker may add (None: no limit)
    max_size: int | None = 2 << 30
    remote: str | None = None             # redis://..., rediss://..., file://...
    remote_read_only: bool = False
    remote_timeout: float = 1.0           # seconds one remote call may wait for an answer
    remote_budget: float = float(BY_KEY["remote_budget"].default)   # seconds all remote calls may take together
    remote_namespace: str = DEFAULT_NAMESPACE
    # the remote cache's key files that are set (options.REMOTE_KEY_OPTIONS -> path)
    remote_keys: dict[str, Path] = dataclasses.field(default_factory=dict)
    werror: bool = False                  # a shader with a warning fails (keeps its last good output)
    depfile_absolute: bool = False        # depfile paths absolute (the sources were given so), else as display()
    stamp: Path | None = None             # touched after every successful build (make has no restat)
    config_file: Path | None = None       # a prerequisite in OUT/manifest.json.d
    rules: FileRules | None = None        # the config's per-file rules ([files])
    stage: ShaderStage | None = None      # --stage: of files named one by one
    output_names: str = DEFAULT_OUTPUT_NAMES  # keep: x.comp.glsl.spv; strip-glsl: x.comp.spv
    allow_outside_sources: bool = False   # build a source whose real path is outside its SRC folder
    report_size: bool = False             # also compile with the profile's defaults, for bytes_saved
    notes: list[str] = dataclasses.field(default_factory=list)   # warnings from reading the config
    # a SRC inside a configured tree -> that tree's folder, which names its outputs (plan.arrange_sources)
    tree_roots: dict[Path, Path] = dataclasses.field(default_factory=dict)
    # the config file's own SRC (its src, or the default shaders/): where its keys must match a shader
    trees: list[Path] = dataclasses.field(default_factory=list)

    def dep_path(self, path: Path | str, output: bool = False) -> str:
        """A path as a depfile names it: as its input was given (the sources,
        or for an ``output`` the output folder), absolute or relative to
        the working folder."""
        absolute = self.out_dir.is_absolute() if output else self.depfile_absolute
        return os.path.abspath(path) if absolute else display(path)
