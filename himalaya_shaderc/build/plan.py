"""Which shaders a build compiles, and where their outputs go."""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from ..errors import UsageError
from ..stages import ShaderStage, stage_of

SKIP_DIRS = {".git", ".hg", ".svn", "__pycache__", "node_modules", ".venv"}


@dataclasses.dataclass(frozen=True)
class ShaderJob:
    source: Path        # absolute
    root: Path          # the source root it was found under
    rel: str            # path relative to root, POSIX
    stage: ShaderStage

    @property
    def output_rel(self) -> str:
        return self.rel + ".spv"


def discover(sources: list[Path], exclude: list[Path]) -> list[ShaderJob]:
    """Every shader under the given folders, plus explicitly named files.
    Raises UsageError for a missing path or an explicit file that is not a
    shader."""
    jobs: dict[Path, ShaderJob] = {}
    excluded = [str(e.resolve()) for e in exclude]
    for src in sources:
        if not src.exists():
            raise UsageError(f"{src}: no such file or folder", hint="pass a shader folder or file")
        if src.is_file():
            st = stage_of(src)
            if st is None:
                raise UsageError(f"{src}: unknown shader extension '{src.suffix}'",
                                 hint="use .vert .frag .comp .geom .tesc .tese .rgen .rchit .rahit .rmiss "
                                      ".rint .rcall .mesh .task, or <name>.<stage>.glsl")
            root = src.parent.resolve()
            path = src.resolve()
            jobs[path] = ShaderJob(path, root, path.name, st)
            continue
        root = src.resolve()
        for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
            dirnames[:] = sorted(d for d in dirnames if d not in SKIP_DIRS and not d.startswith(".")
                                 and str(Path(dirpath, d)) not in excluded)
            for name in sorted(filenames):
                if name.startswith("."):
                    continue
                st = stage_of(name)
                if st is None:
                    continue
                path = Path(dirpath, name)
                if path.is_symlink() and not path.exists():
                    continue
                rel = path.relative_to(root).as_posix()
                jobs.setdefault(path, ShaderJob(path, root, rel, st))
    return sorted(jobs.values(), key=lambda j: (str(j.root), j.rel))
