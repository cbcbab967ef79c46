"""ShaderStage and the file-extension map."""
from __future__ import annotations

import enum
from pathlib import PurePath


class ShaderStage(str, enum.Enum):
    VERTEX = "vert"
    FRAGMENT = "frag"
    COMPUTE = "comp"
    GEOMETRY = "geom"
    TESS_CONTROL = "tesc"
    TESS_EVALUATION = "tese"
    RAYGEN = "rgen"
    CLOSEST_HIT = "rchit"
    ANY_HIT = "rahit"
    MISS = "rmiss"
    INTERSECTION = "rint"
    CALLABLE = "rcall"
    MESH = "mesh"
    TASK = "task"

    @property
    def is_ray_tracing(self) -> bool:
        return self in _RT


_RT = {ShaderStage.RAYGEN, ShaderStage.CLOSEST_HIT, ShaderStage.ANY_HIT, ShaderStage.MISS,
       ShaderStage.INTERSECTION, ShaderStage.CALLABLE}
EXTENSIONS = {s.value: s for s in ShaderStage}
HEADER_SUFFIX = ".glsl"


def stage_of(path: str | PurePath) -> ShaderStage | None:
    """The stage a file name implies (`x.frag`, `x.frag.glsl`), or None for a
    header (`x.glsl`) or an unknown extension."""
    name = path.rpartition("/")[2] if isinstance(path, str) else path.name
    parts = name.split(".")
    if len(parts) >= 2 and parts[-1] in EXTENSIONS:
        return EXTENSIONS[parts[-1]]
    if len(parts) >= 3 and parts[-1] == "glsl" and parts[-2] in EXTENSIONS:
        return EXTENSIONS[parts[-2]]
    return None


def is_header(path: str | PurePath) -> bool:
    return PurePath(path).name.endswith(HEADER_SUFFIX) and stage_of(path) is None
