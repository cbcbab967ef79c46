"""The raw layer of pipelines.toml: the keys each table allows, where a
key sits in the file (Ctx), and typed reads of one key whose errors name
the file, the line, the pipeline and the key, and suggest the closest
known name for a typo.
"""
from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

from ..config import DEFINE_RE, define_value_problem, did_you_mean, toml_define
from ..errors import ConfigError
from ..stages import ShaderStage, stage_of
from ..tomltext import header_lines
from ..variant import ordered
from .model import BlendAttachment, DepthBias, Defines, ShaderRef

TOP_KEYS = ("target_env", "enables", "swapchain_formats", "layouts", "templates", "graphics", "compute", "ray_tracing")
LAYOUT_KEYS = ("bindings", "push_descriptor", "requires")
BINDING_KEYS = ("binding", "type", "count", "stages", "flags")
PUSH_KEYS = ("stages", "offset", "size")
COMMON_KEYS = ("name", "extends", "requires", "layouts", "push_constants")
GRAPHICS_KEYS = COMMON_KEYS + ("vertex", "tess_control", "tess_evaluation", "geometry", "task", "mesh",
                               "patch_control_points", "fragment", "vertex_bindings", "vertex_attributes", "topology",
                               "samples", "color_formats", "depth_format", "stencil_format", "blend",
                               "dynamic_states", "cull_mode", "front_face", "polygon_mode", "depth_test",
                               "depth_write", "depth_compare_op", "depth_bias", "specialization")
COMPUTE_KEYS = COMMON_KEYS + ("shader", "specialization")
RT_KEYS = COMMON_KEYS + ("raygen", "miss", "hit_groups", "callable", "max_recursion_depth")
HIT_KEYS = ("closest_hit", "any_hit", "intersection")
SHADER_KEYS = ("path", "defines")
VB_KEYS = ("binding", "stride", "input_rate")
VA_KEYS = ("location", "binding", "format", "offset")
BLEND_KEYS = tuple(f.name for f in dataclasses.fields(BlendAttachment))
DEPTH_BIAS_KEYS = tuple(f.name for f in dataclasses.fields(DepthBias))
MAX_U32 = 2**32 - 1
SAMPLE_COUNTS = (1, 2, 4, 8, 16, 32, 64)
# color_formats = ["swapchain"]: the formats presentable surfaces commonly offer, unless the file's
# swapchain_formats lists those its renderer picks from
SWAPCHAIN_FORMATS = ("b8g8r8a8_unorm", "b8g8r8a8_srgb", "r8g8b8a8_unorm", "r8g8b8a8_srgb",
                     "a2b10g10r10_unorm_pack32")


class Ctx:
    """Where we are in the file, for error messages."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.lines = text.splitlines()
        self._headers: dict[str, list[int]] | None = None      # header text -> its lines, built on first use
        self.counters: dict[str, int] = {}
        self.templates: list[tuple[str, int]] = []   # (name, line) of the templates being applied, nearest first
        self.swapchain_formats: tuple[str, ...] = SWAPCHAIN_FORMATS   # what color_formats = ["swapchain"] stands for

    def _table_end(self, start: int) -> int:
        """The line after the table that starts at ``start``."""
        for i in range(start, len(self.lines)):
            if re.match(r"^\s*\[", self.lines[i]):
                return i + 1
        return len(self.lines) + 1

    def header_line(self, header: str, index: int) -> int | None:
        """Line of the ``index``-th ``[[header]]`` (or ``[header]``)."""
        if self._headers is None:
            self._headers = header_lines(self.lines)
        found = self._headers.get(header, [])
        return found[index] if 0 <= index < len(found) else None

    def key_line(self, key: str, start: int | None) -> int | None:
        """First line at or after ``start`` (inside the same table) that sets
        ``key``; else in the template being applied; else ``start``."""
        found = self._find_key(key, start)
        for _, tline in self.templates:
            if found is not None:
                break
            if start != tline:
                found = self._find_key(key, tline)
        return found or start

    def top_line(self, key: str) -> int | None:
        """Line of top-level ``key``: set before the first table, or the
        first table header it starts (``[key]``, ``[key.x]``, ``[[key]]``)."""
        header = re.compile(rf"""^\s*\[\[?\s*(["']?){re.escape(key)}\1\s*[.\]]""")
        for i, line in enumerate(self.lines, 1):
            if header.match(line):
                return i
        return self._find_key(key, 1)

    def _find_key(self, key: str, start: int | None) -> int | None:
        pat = re.compile(rf"(^|[{{,\s])\"?{re.escape(key)}\"?\s*=")
        begin = (start or 1) - 1
        for i in range(begin, len(self.lines)):
            line = self.lines[i]
            if i > begin and re.match(r"^\s*\[", line):
                break
            if pat.search(line.split("#", 1)[0]):
                return i + 1
        return None

    def error(self, message: str, line: int | None, pipeline: str | None = None, key: str | None = None,
              hint: str | None = None) -> ConfigError:
        where = []
        if pipeline:
            where.append(f"pipeline '{pipeline}'")
            for tname, tline in self.templates:
                if line is not None and tline <= line < self._table_end(tline):
                    where[-1] += f" (from template '{tname}' at line {tline})"
        if key:
            where.append(f"key '{key}'")
        prefix = (", ".join(where) + ": ") if where else ""
        return ConfigError(prefix + message, file=str(self.path), line=line, hint=hint)


def check_keys(ctx: Ctx, table: dict[str, Any], allowed: tuple[str, ...], line: int | None,
               pipeline: str | None, what: str) -> None:
    for k in table:
        if k not in allowed:
            raise ctx.error(f"unknown key '{k}' in {what}; {did_you_mean(k, allowed)}",
                            ctx.key_line(k, line), pipeline)


def typed(ctx: Ctx, table: dict[str, Any], key: str, types: tuple[type, ...], line: int | None,
          pipeline: str | None, default: Any = ..., what: str = "") -> Any:
    if key not in table:
        if default is ...:
            raise ctx.error(f"missing required key '{key}'{what}", line, pipeline)
        return default
    v = table[key]
    ok = isinstance(v, types) and not (isinstance(v, bool) and bool not in types)
    if not ok:
        names = " or ".join({"str": "a string", "int": "an integer", "bool": "true or false",
                             "list": "an array", "dict": "a table", "float": "a number"}[t.__name__]
                            for t in types)
        raise ctx.error(f"must be {names}, not {tname(v)}", ctx.key_line(key, line), pipeline, key)
    if isinstance(v, float) and not math.isfinite(v):
        raise ctx.error(f"must be a finite number, not {v}", ctx.key_line(key, line), pipeline, key)
    return v


def tname(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return {int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(v), type(v).__name__)


def uint(ctx: Ctx, table: dict[str, Any], key: str, line: int | None, pipeline: str | None,
         default: Any = ..., minimum: int = 0, maximum: int = MAX_U32) -> int:
    v = typed(ctx, table, key, (int,), line, pipeline, default)
    if not minimum <= v <= maximum:
        raise ctx.error(f"must be between {minimum} and {maximum}, not {v}", ctx.key_line(key, line),
                        pipeline, key)
    return int(v)


def enum(ctx: Ctx, table: dict[str, Any], key: str, choices: tuple[str, ...], line: int | None,
         pipeline: str | None, default: Any = ...) -> str:
    v = typed(ctx, table, key, (str,), line, pipeline, default)
    return enum_value(ctx, v, key, choices, line, pipeline)


def enum_value(ctx: Ctx, v: str, key: str, choices: tuple[str, ...], line: int | None,
               pipeline: str | None) -> str:
    norm = v.lower()
    if norm not in choices:
        hint = did_you_mean(norm, choices, "values")
        if len(choices) > 40 and not hint.startswith("did"):
            hint = "names are Vulkan enumerants without their prefix, in lower case"
        raise ctx.error(f"unknown value '{v}'; {hint}", ctx.key_line(key, line), pipeline, key)
    return norm


def enum_list(ctx: Ctx, table: dict[str, Any], key: str, choices: tuple[str, ...], line: int | None,
              pipeline: str | None, default: Any = ..., unique: bool = True) -> tuple[str, ...]:
    v = typed(ctx, table, key, (list,), line, pipeline, default)
    out = []
    for item in v:
        if not isinstance(item, str):
            raise ctx.error(f"every entry must be a string, not {tname(item)}", ctx.key_line(key, line),
                            pipeline, key)
        out.append(enum_value(ctx, item, key, choices, line, pipeline))
    if unique and len(set(out)) != len(out):
        dup = next(x for x in out if out.count(x) > 1)
        raise ctx.error(f"'{dup}' is listed twice", ctx.key_line(key, line), pipeline, key)
    return tuple(out)


def table_list(ctx: Ctx, table: dict[str, Any], key: str, line: int | None, pipeline: str | None) -> list[dict[str, Any]]:
    v = typed(ctx, table, key, (list,), line, pipeline, [])
    for item in v:
        if not isinstance(item, dict):
            raise ctx.error(f"every entry must be a table, not {tname(item)}", ctx.key_line(key, line),
                            pipeline, key)
    return list(v)


def read_shader(ctx: Ctx, value: Any, key: str, line: int | None, pipeline: str,
                want: tuple[ShaderStage, ...]) -> ShaderRef:
    kline = ctx.key_line(key, line)
    defines: Defines = ()
    if isinstance(value, dict):
        check_keys(ctx, value, SHADER_KEYS, kline, pipeline, f"shader '{key}'")
        rel = typed(ctx, value, "path", (str,), kline, pipeline, what=f" in shader '{key}'")
        raw_defs = typed(ctx, value, "defines", (dict,), kline, pipeline, {})
        defs = []
        for n, v in raw_defs.items():
            if not DEFINE_RE.match(n):
                raise ctx.error(f"bad define name '{n}': must be a C identifier", kline, pipeline, key)
            why = define_value_problem(v)
            if why is not None:
                raise ctx.error(f"define {n} = {v!r} {why}", kline, pipeline, key)
            defs.append((n, toml_define(v)))
        defines = ordered(defs)
    elif isinstance(value, str):
        rel = value
    else:
        raise ctx.error(f"a shader is a path string or a table {{ path = ..., defines = {{...}} }}, not "
                        f"{tname(value)}", kline, pipeline, key)
    if not rel or "\0" in rel:
        raise ctx.error("empty shader path", kline, pipeline, key)
    base = ctx.path.parent.resolve()
    full = (base / rel).resolve()
    if Path(rel).is_absolute() or (full != base and base not in full.parents):
        raise ctx.error(f"shader path '{rel}' leaves the folder of the pipelines file", kline, pipeline, key,
                        hint="shader paths are relative to the TOML file and stay inside its folder")
    if not full.is_file():
        raise ctx.error(f"shader file '{rel}' not found (looked for {full})", kline, pipeline, key,
                        hint="paths are relative to the pipelines TOML file")
    stage = stage_of(full)
    if stage is None or stage not in want:
        names = ", ".join("." + s.value for s in want)
        raise ctx.error(f"'{rel}' is not a {key.replace('_', ' ')} shader (expected {names})", kline,
                        pipeline, key)
    return ShaderRef(full, rel, stage, defines)


def read_requires(ctx: Ctx, t: dict[str, Any], line: int | None, pipeline: str | None,
                  key: str = "requires") -> tuple[str, ...]:
    """``requires = ["ray_tracing_pipeline", "!mesh_shader", ...]``: device features (snake case) or
    extensions the pipeline needs, or with ``!`` those it is for devices without. ``key``: the
    key's name in messages (``enables`` reads the same names at the top of the file)."""
    from .features import requirement_key, requirement_names

    out: list[str] = []
    kline = ctx.key_line(key, line) if key == "requires" else line
    for item in typed(ctx, t, "requires", (list,), line, pipeline, []) if key == "requires" else _listed(ctx, t, line, key):
        if not isinstance(item, str):
            raise ctx.error(f"every entry must be a string, not {tname(item)}", kline, pipeline, key)
        req = requirement_key(item)
        if req is None:
            raise ctx.error(f"unknown device feature '{item}'; {did_you_mean(item, tuple(requirement_names()), 'features')}",
                            kline, pipeline, key,
                            hint="name a Vulkan feature in snake case (ray_tracing_pipeline) or an extension "
                                 "(VK_EXT_mesh_shader)")
        if (req[1:] if req.startswith("!") else "!" + req) in out:
            raise ctx.error(f"'{item}' contradicts another entry: a pipeline cannot both need and exclude it",
                            kline, pipeline, key)
        out.append(req)
    return tuple(dict.fromkeys(out))


def _listed(ctx: Ctx, t: dict[str, Any], line: int | None, key: str) -> list[Any]:
    """A top-level list of requirement names (``enables``)."""
    v = t["requires"]
    if not isinstance(v, list):
        raise ctx.error(f"must be an array, not {tname(v)}", line, key=key)
    return v
