"""pipelines.toml: raw TOML -> validated, frozen pipeline descriptions.

Every error names the file, the line, the pipeline and the key, says what
was expected, and suggests the closest known name for a typo. Shader paths
are relative to the TOML file and must stay inside its folder.
"""
from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from pathlib import Path
from typing import Any, Callable

from ..config import DEFINE_RE, did_you_mean
from ..errors import ConfigError
from ..stages import ShaderStage, stage_of
from . import enums

Defines = tuple[tuple[str, str | None], ...]


@dataclasses.dataclass(frozen=True)
class ShaderRef:
    path: Path              # absolute
    rel: str                # as written, relative to the TOML file
    stage: ShaderStage
    defines: Defines = ()

    @property
    def variant(self) -> str:
        """A stable name for this source + defines combination."""
        if not self.defines:
            return self.rel
        return self.rel + "[" + ",".join(n if v is None else f"{n}={v}" for n, v in self.defines) + "]"


@dataclasses.dataclass(frozen=True)
class BindingDesc:
    binding: int
    type: str
    count: int
    stages: tuple[str, ...]
    flags: tuple[str, ...] = ()


@dataclasses.dataclass(frozen=True)
class SetLayoutDesc:
    name: str
    bindings: tuple[BindingDesc, ...]
    push_descriptor: bool = False
    requires: tuple[str, ...] = ()   # requirement keys (features.requirement_key)

    def binding(self, n: int) -> BindingDesc | None:
        return next((b for b in self.bindings if b.binding == n), None)

    @property
    def update_after_bind(self) -> bool:
        return any("update_after_bind" in b.flags for b in self.bindings)


@dataclasses.dataclass(frozen=True)
class PushConstantRange:
    stages: tuple[str, ...]
    offset: int
    size: int


@dataclasses.dataclass(frozen=True)
class VertexBinding:
    binding: int
    stride: int
    input_rate: str = "vertex"


@dataclasses.dataclass(frozen=True)
class VertexAttribute:
    location: int
    binding: int
    format: str
    offset: int


@dataclasses.dataclass(frozen=True)
class BlendAttachment:
    enable: bool = False
    src_color: str = "one"
    dst_color: str = "zero"
    color_op: str = "add"
    src_alpha: str = "one"
    dst_alpha: str = "zero"
    alpha_op: str = "add"
    write_mask: str = "rgba"


@dataclasses.dataclass(frozen=True)
class DepthBias:
    """Static depth-bias values; with the depth_bias dynamic state the
    command buffer sets them instead."""
    constant: float = 0.0
    slope: float = 0.0
    clamp: float = 0.0


@dataclasses.dataclass(frozen=True)
class HitGroup:
    closest_hit: ShaderRef | None = None
    any_hit: ShaderRef | None = None
    intersection: ShaderRef | None = None

    def shaders(self) -> tuple[ShaderRef, ...]:
        return tuple(s for s in (self.closest_hit, self.any_hit, self.intersection) if s is not None)


@dataclasses.dataclass(frozen=True)
class PipelineDesc:
    name: str
    kind: str                                   # graphics | compute | ray_tracing
    layouts: tuple[SetLayoutDesc, ...]
    push_constants: tuple[PushConstantRange, ...]
    line: int | None = dataclasses.field(compare=False)   # where it is written, not what it is
    # requirement keys: on a device lacking one the pipeline is skipped, not failed (its own
    # `requires`, its layouts', and the sample count or format it was expanded for)
    requires: tuple[str, ...] = dataclasses.field(default=(), kw_only=True)
    group: str = dataclasses.field(default="", kw_only=True)   # the name as written, before expansion

    def shaders(self) -> tuple[ShaderRef, ...]:
        raise NotImplementedError


@dataclasses.dataclass(frozen=True)
class GraphicsPipelineDesc(PipelineDesc):
    vertex: ShaderRef
    fragment: ShaderRef | None
    vertex_bindings: tuple[VertexBinding, ...]
    vertex_attributes: tuple[VertexAttribute, ...]
    topology: str
    samples: int
    color_formats: tuple[str, ...]
    depth_format: str
    stencil_format: str
    blend: tuple[BlendAttachment, ...]
    dynamic_states: tuple[str, ...]
    cull_mode: str
    front_face: str
    polygon_mode: str
    depth_test: bool
    depth_write: bool
    depth_compare_op: str
    depth_bias: DepthBias | None = None   # None: depthBiasEnable is false

    def shaders(self) -> tuple[ShaderRef, ...]:
        return (self.vertex,) + ((self.fragment,) if self.fragment else ())


@dataclasses.dataclass(frozen=True)
class ComputePipelineDesc(PipelineDesc):
    shader: ShaderRef
    specialization: tuple[tuple[int, int | float | bool], ...]

    def shaders(self) -> tuple[ShaderRef, ...]:
        return (self.shader,)


@dataclasses.dataclass(frozen=True)
class RTPipelineDesc(PipelineDesc):
    raygen: ShaderRef
    miss: tuple[ShaderRef, ...]
    hit_groups: tuple[HitGroup, ...]
    callable: tuple[ShaderRef, ...]
    max_recursion_depth: int

    def shaders(self) -> tuple[ShaderRef, ...]:
        out = [self.raygen, *self.miss]
        for g in self.hit_groups:
            out += g.shaders()
        return tuple(out) + self.callable


@dataclasses.dataclass(frozen=True)
class PipelineFile:
    path: Path
    layouts: dict[str, SetLayoutDesc]
    pipelines: tuple[PipelineDesc, ...]

    def pipeline(self, name: str) -> PipelineDesc | None:
        return next((p for p in self.pipelines if p.name == name), None)

    def shaders(self) -> list[ShaderRef]:
        """Every distinct shader variant the pipelines use, in first-use order."""
        seen: dict[tuple[Path, Defines], ShaderRef] = {}
        for p in self.pipelines:
            for s in p.shaders():
                seen.setdefault((s.path, s.defines), s)
        return list(seen.values())


# ---------------------------------------------------------------- raw layer

TOP_KEYS = ("layouts", "templates", "graphics", "compute", "ray_tracing")
LAYOUT_KEYS = ("bindings", "push_descriptor", "requires")
BINDING_KEYS = ("binding", "type", "count", "stages", "flags")
PUSH_KEYS = ("stages", "offset", "size")
COMMON_KEYS = ("name", "extends", "requires", "layouts", "push_constants")
GRAPHICS_KEYS = COMMON_KEYS + ("vertex", "fragment", "vertex_bindings", "vertex_attributes", "topology",
                               "samples", "color_formats", "depth_format", "stencil_format", "blend",
                               "dynamic_states", "cull_mode", "front_face", "polygon_mode", "depth_test",
                               "depth_write", "depth_compare_op", "depth_bias")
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
# color_formats = ["swapchain"]: the formats presentable surfaces commonly offer
SWAPCHAIN_FORMATS = ("b8g8r8a8_unorm", "b8g8r8a8_srgb", "r8g8b8a8_unorm", "r8g8b8a8_srgb",
                     "a2b10g10r10_unorm_pack32")


class _Ctx:
    """Where we are in the file, for error messages."""

    def __init__(self, path: Path, text: str) -> None:
        self.path = path
        self.lines = text.splitlines()
        self.counters: dict[str, int] = {}
        self.templates: list[tuple[str, int]] = []   # (name, line) of the templates being applied, nearest first

    def _table_end(self, start: int) -> int:
        """The line after the table that starts at ``start``."""
        for i in range(start, len(self.lines)):
            if re.match(r"^\s*\[", self.lines[i]):
                return i + 1
        return len(self.lines) + 1

    def header_line(self, header: str, index: int) -> int | None:
        """Line of the ``index``-th ``[[header]]`` (or ``[header]``)."""
        n = -1
        pat = re.compile(rf"^\s*\[\[?\s*{re.escape(header)}\s*\]\]?\s*(#.*)?$")
        for i, line in enumerate(self.lines, 1):
            if pat.match(line):
                n += 1
                if n == index:
                    return i
        return None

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


def load_pipeline_file(path: str | Path) -> PipelineFile:
    """Parse and validate a pipelines TOML file. Raises ConfigError."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise ConfigError("no such pipelines file", file=str(path),
                          hint="pass the path of a pipelines TOML file (default shaders/pipelines.toml)") from None
    except IsADirectoryError:
        raise ConfigError("is a folder, not a pipelines TOML file", file=str(path)) from None
    except OSError as e:
        raise ConfigError(f"cannot read: {e.strerror}", file=str(path)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        line = raw[:e.start].count(b"\n") + 1
        raise ConfigError("not UTF-8 text", file=str(path), line=line) from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        m = re.search(r"\(at line (\d+), column (\d+)\)", str(e))
        raise ConfigError(f"TOML syntax error: {str(e).split(' (at line')[0]}", file=str(path),
                          line=int(m.group(1)) if m else None, col=int(m.group(2)) if m else None) from None
    except RecursionError:
        raise ConfigError("TOML nesting too deep", file=str(path)) from None
    ctx = _Ctx(path, text)
    return _build(ctx, data)


def _check_keys(ctx: _Ctx, table: dict[str, Any], allowed: tuple[str, ...], line: int | None,
                pipeline: str | None, what: str) -> None:
    for k in table:
        if k not in allowed:
            raise ctx.error(f"unknown key '{k}' in {what}; {did_you_mean(k, allowed)}",
                            ctx.key_line(k, line), pipeline)


def _typed(ctx: _Ctx, table: dict[str, Any], key: str, types: tuple[type, ...], line: int | None,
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
        raise ctx.error(f"must be {names}, not {_tname(v)}", ctx.key_line(key, line), pipeline, key)
    if isinstance(v, float) and not math.isfinite(v):
        raise ctx.error(f"must be a finite number, not {v}", ctx.key_line(key, line), pipeline, key)
    return v


def _tname(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean"
    if isinstance(v, float) and not math.isfinite(v):
        return str(v)
    return {int: "an integer", float: "a number", str: "a string", list: "an array",
            dict: "a table"}.get(type(v), type(v).__name__)


def _uint(ctx: _Ctx, table: dict[str, Any], key: str, line: int | None, pipeline: str | None,
          default: Any = ..., minimum: int = 0, maximum: int = MAX_U32) -> int:
    v = _typed(ctx, table, key, (int,), line, pipeline, default)
    if not minimum <= v <= maximum:
        raise ctx.error(f"must be between {minimum} and {maximum}, not {v}", ctx.key_line(key, line),
                        pipeline, key)
    return int(v)


def _enum(ctx: _Ctx, table: dict[str, Any], key: str, choices: tuple[str, ...], line: int | None,
          pipeline: str | None, default: Any = ...) -> str:
    v = _typed(ctx, table, key, (str,), line, pipeline, default)
    return _enum_value(ctx, v, key, choices, line, pipeline)


def _enum_value(ctx: _Ctx, v: str, key: str, choices: tuple[str, ...], line: int | None,
                pipeline: str | None) -> str:
    norm = v.lower()
    if norm not in choices:
        hint = did_you_mean(norm, choices)
        if len(choices) > 40 and not hint.startswith("did"):
            hint = "names are Vulkan enumerants without their prefix, in lower case"
        raise ctx.error(f"unknown value '{v}'; {hint}", ctx.key_line(key, line), pipeline, key)
    return norm


def _enum_list(ctx: _Ctx, table: dict[str, Any], key: str, choices: tuple[str, ...], line: int | None,
               pipeline: str | None, default: Any = ..., unique: bool = True) -> tuple[str, ...]:
    v = _typed(ctx, table, key, (list,), line, pipeline, default)
    out = []
    for item in v:
        if not isinstance(item, str):
            raise ctx.error(f"every entry must be a string, not {_tname(item)}", ctx.key_line(key, line),
                            pipeline, key)
        out.append(_enum_value(ctx, item, key, choices, line, pipeline))
    if unique and len(set(out)) != len(out):
        dup = next(x for x in out if out.count(x) > 1)
        raise ctx.error(f"'{dup}' is listed twice", ctx.key_line(key, line), pipeline, key)
    return tuple(out)


def _tables(ctx: _Ctx, table: dict[str, Any], key: str, line: int | None, pipeline: str | None) -> list[dict[str, Any]]:
    v = _typed(ctx, table, key, (list,), line, pipeline, [])
    for item in v:
        if not isinstance(item, dict):
            raise ctx.error(f"every entry must be a table, not {_tname(item)}", ctx.key_line(key, line),
                            pipeline, key)
    return list(v)


def _shader(ctx: _Ctx, value: Any, key: str, line: int | None, pipeline: str,
            want: tuple[ShaderStage, ...]) -> ShaderRef:
    kline = ctx.key_line(key, line)
    defines: Defines = ()
    if isinstance(value, dict):
        _check_keys(ctx, value, SHADER_KEYS, kline, pipeline, f"shader '{key}'")
        rel = _typed(ctx, value, "path", (str,), kline, pipeline, what=f" in shader '{key}'")
        raw_defs = _typed(ctx, value, "defines", (dict,), kline, pipeline, {})
        defs = []
        for n, v in raw_defs.items():
            if not DEFINE_RE.match(n):
                raise ctx.error(f"bad define name '{n}': must be a C identifier", kline, pipeline, key)
            if isinstance(v, bool):
                defs.append((n, None) if v else (n, "0"))
            elif isinstance(v, int):
                defs.append((n, str(v)))
            elif isinstance(v, float) and math.isfinite(v):
                defs.append((n, repr(v)))
            elif isinstance(v, str) and "\n" not in v:
                defs.append((n, v))
            else:
                raise ctx.error(f"define '{n}' must be a string, integer, finite number or boolean", kline,
                                pipeline, key)
        defines = tuple(sorted(defs, key=lambda d: (d[0], d[1] or "")))
    elif isinstance(value, str):
        rel = value
    else:
        raise ctx.error(f"a shader is a path string or a table {{ path = ..., defines = {{...}} }}, not "
                        f"{_tname(value)}", kline, pipeline, key)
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


def _layouts(ctx: _Ctx, data: dict[str, Any]) -> dict[str, SetLayoutDesc]:
    raw = data.get("layouts", {})
    if not isinstance(raw, dict):
        raise ctx.error(f"'layouts' must be a table of named descriptor set layouts, not {_tname(raw)}",
                        ctx.key_line("layouts", 1))
    out = {}
    stage_names = tuple(enums.STAGES)
    for name, table in raw.items():
        line = ctx.header_line(f"layouts.{name}", 0) or ctx.key_line(name, 1)
        if not isinstance(table, dict):
            raise ctx.error(f"layout '{name}' must be a table, not {_tname(table)}", line)
        _check_keys(ctx, table, LAYOUT_KEYS, line, None, f"layout '{name}'")
        push = _typed(ctx, table, "push_descriptor", (bool,), line, None, False)
        requires = _requires(ctx, table, line, None)
        bindings: list[BindingDesc] = []
        for b in _tables(ctx, table, "bindings", line, None):
            _check_keys(ctx, b, BINDING_KEYS, line, None, f"a binding of layout '{name}'")
            num = _uint(ctx, b, "binding", line, None)
            what = f"layout '{name}' binding {num}"
            dtype = _enum(ctx, b, "type", tuple(enums.DESCRIPTOR_TYPES), line, None)
            count = _uint(ctx, b, "count", line, None, 1, maximum=1 << 20)
            stages = _enum_list(ctx, b, "stages", stage_names, line, None)
            if not stages:
                raise ctx.error(f"{what}: 'stages' cannot be empty", ctx.key_line("stages", line))
            flags = _enum_list(ctx, b, "flags", tuple(enums.BINDING_FLAGS), line, None, [])
            if any(x.binding == num for x in bindings):
                raise ctx.error(f"layout '{name}' declares binding {num} twice", line)
            if push and "update_after_bind" in flags:
                raise ctx.error(f"{what}: a push-descriptor layout cannot use update_after_bind", line)
            if push and dtype in ("uniform_buffer_dynamic", "storage_buffer_dynamic"):
                raise ctx.error(f"{what}: a push-descriptor layout cannot hold dynamic buffers", line)
            bindings.append(BindingDesc(num, dtype, count, stages, flags))
        if bindings:
            top = max(bindings, key=lambda b: b.binding)
            for b in bindings:
                if "variable_count" in b.flags and b is not top:
                    raise ctx.error(f"layout '{name}' binding {b.binding}: variable_count is only allowed on "
                                    f"the highest binding ({top.binding})", line)
        out[name] = SetLayoutDesc(name, tuple(sorted(bindings, key=lambda b: b.binding)), push, requires)
    return out


def _requires(ctx: _Ctx, t: dict[str, Any], line: int | None, pipeline: str | None) -> tuple[str, ...]:
    """``requires = ["ray_tracing_pipeline", ...]``: device features (snake case) or extensions."""
    from .features import requirement_key, requirement_names

    out = []
    for item in _typed(ctx, t, "requires", (list,), line, pipeline, []):
        if not isinstance(item, str):
            raise ctx.error(f"every entry must be a string, not {_tname(item)}", ctx.key_line("requires", line),
                            pipeline, "requires")
        key = requirement_key(item)
        if key is None:
            raise ctx.error(f"unknown device feature '{item}'; {did_you_mean(item, tuple(requirement_names()))}",
                            ctx.key_line("requires", line), pipeline, "requires",
                            hint="name a Vulkan feature in snake case (ray_tracing_pipeline) or an extension "
                                 "(VK_EXT_mesh_shader)")
        out.append(key)
    return tuple(dict.fromkeys(out))


def _common(ctx: _Ctx, t: dict[str, Any], line: int | None, name: str,
            layouts: dict[str, SetLayoutDesc]) -> tuple[tuple[SetLayoutDesc, ...], tuple[PushConstantRange, ...]]:
    names = _typed(ctx, t, "layouts", (list,), line, name, [])
    sets = []
    for n in names:
        if not isinstance(n, str):
            raise ctx.error(f"layouts are named by strings, not {_tname(n)}", ctx.key_line("layouts", line),
                            name, "layouts")
        if n not in layouts:
            raise ctx.error(f"unknown layout '{n}'; {did_you_mean(n, tuple(layouts)) if layouts else 'no layouts are declared'}",
                            ctx.key_line("layouts", line), name, "layouts")
        sets.append(layouts[n])
    if sum(1 for s in sets if s.push_descriptor) > 1:
        raise ctx.error("at most one push-descriptor set per pipeline", ctx.key_line("layouts", line), name,
                        "layouts")
    ranges = []
    for r in _tables(ctx, t, "push_constants", line, name):
        _check_keys(ctx, r, PUSH_KEYS, ctx.key_line("push_constants", line), name, "a push-constant range")
        stages = _enum_list(ctx, r, "stages", tuple(enums.STAGES), line, name)
        offset = _uint(ctx, r, "offset", line, name, 0)
        size = _uint(ctx, r, "size", line, name, minimum=4)
        if offset % 4 or size % 4:
            raise ctx.error(f"push-constant offset {offset} and size {size} must be multiples of 4",
                            ctx.key_line("push_constants", line), name, "push_constants")
        if not stages:
            raise ctx.error("'stages' cannot be empty", ctx.key_line("push_constants", line), name,
                            "push_constants")
        ranges.append(PushConstantRange(stages, offset, size))
    return tuple(sets), tuple(ranges)


def _graphics(ctx: _Ctx, t: dict[str, Any], line: int | None, name: str,
              layouts: dict[str, SetLayoutDesc]) -> list[GraphicsPipelineDesc]:
    _check_keys(ctx, t, GRAPHICS_KEYS, line, name, "a graphics pipeline")
    sets, ranges = _common(ctx, t, line, name, layouts)
    if "vertex" not in t:
        raise ctx.error("missing required key 'vertex' (the vertex shader)", line, name)
    vertex = _shader(ctx, t["vertex"], "vertex", line, name, (ShaderStage.VERTEX,))
    fragment = None
    if "fragment" in t:
        fragment = _shader(ctx, t["fragment"], "fragment", line, name, (ShaderStage.FRAGMENT,))
    vbs = []
    for b in _tables(ctx, t, "vertex_bindings", line, name):
        _check_keys(ctx, b, VB_KEYS, ctx.key_line("vertex_bindings", line), name, "a vertex binding")
        vb = VertexBinding(_uint(ctx, b, "binding", line, name), _uint(ctx, b, "stride", line, name),
                           _enum(ctx, b, "input_rate", enums.INPUT_RATES, line, name, "vertex"))
        if any(x.binding == vb.binding for x in vbs):
            raise ctx.error(f"vertex binding {vb.binding} declared twice", ctx.key_line("vertex_bindings", line),
                            name, "vertex_bindings")
        vbs.append(vb)
    formats = enums.format_names()
    vas = []
    for a in _tables(ctx, t, "vertex_attributes", line, name):
        _check_keys(ctx, a, VA_KEYS, ctx.key_line("vertex_attributes", line), name, "a vertex attribute")
        va = VertexAttribute(_uint(ctx, a, "location", line, name), _uint(ctx, a, "binding", line, name, 0),
                             _enum(ctx, a, "format", formats, line, name), _uint(ctx, a, "offset", line, name, 0))
        if va.format == "undefined":
            raise ctx.error(f"vertex attribute {va.location}: format cannot be 'undefined'",
                            ctx.key_line("vertex_attributes", line), name, "format")
        if any(x.location == va.location for x in vas):
            raise ctx.error(f"vertex attribute location {va.location} declared twice",
                            ctx.key_line("vertex_attributes", line), name, "vertex_attributes")
        if not any(b.binding == va.binding for b in vbs):
            raise ctx.error(f"vertex attribute {va.location} uses binding {va.binding}, which is not in "
                            "vertex_bindings", ctx.key_line("vertex_attributes", line), name, "vertex_attributes")
        vas.append(va)
    counts, sample_set = _samples(ctx, t, line, name)
    # one entry per attachment: a G-buffer often has several of one format
    color = _enum_list(ctx, t, "color_formats", formats + ("swapchain",), line, name, [], unique=False)
    if color.count("swapchain") > 1:
        raise ctx.error("'swapchain' can stand for one attachment only", ctx.key_line("color_formats", line),
                        name, "color_formats")
    if "undefined" in color:
        raise ctx.error("a colour attachment format cannot be 'undefined'", ctx.key_line("color_formats", line),
                        name, "color_formats")
    depth = _enum(ctx, t, "depth_format", formats, line, name, "undefined")
    stencil = _enum(ctx, t, "stencil_format", formats, line, name, "undefined")
    if depth != "undefined" and not (depth.startswith("d") and depth[1:3].isdigit()):
        raise ctx.error(f"'{depth}' is not a depth format", ctx.key_line("depth_format", line), name, "depth_format")
    if stencil != "undefined" and "s8" not in stencil:
        raise ctx.error(f"'{stencil}' is not a stencil format", ctx.key_line("stencil_format", line), name,
                        "stencil_format")
    blend = []
    for b in _tables(ctx, t, "blend", line, name):
        bl = ctx.key_line("blend", line)
        _check_keys(ctx, b, BLEND_KEYS, bl, name, "a blend attachment")
        mask = _typed(ctx, b, "write_mask", (str,), bl, name, "rgba")
        if not mask or any(c not in "rgba" for c in mask.lower()) or len(set(mask.lower())) != len(mask):
            raise ctx.error(f"write_mask '{mask}' must be letters from 'rgba', each once", bl, name, "write_mask")
        blend.append(BlendAttachment(
            _typed(ctx, b, "enable", (bool,), bl, name, False),
            _enum(ctx, b, "src_color", enums.BLEND_FACTORS, bl, name, "one"),
            _enum(ctx, b, "dst_color", enums.BLEND_FACTORS, bl, name, "zero"),
            _enum(ctx, b, "color_op", enums.BLEND_OPS, bl, name, "add"),
            _enum(ctx, b, "src_alpha", enums.BLEND_FACTORS, bl, name, "one"),
            _enum(ctx, b, "dst_alpha", enums.BLEND_FACTORS, bl, name, "zero"),
            _enum(ctx, b, "alpha_op", enums.BLEND_OPS, bl, name, "add"), mask.lower()))
    if not blend:
        blend = [BlendAttachment() for _ in color]
    dyn = _enum_list(ctx, t, "dynamic_states", enums.DYNAMIC_STATES, line, name, list(enums.DEFAULT_DYNAMIC_STATES))
    bias = _depth_bias(ctx, t, line, name)
    base = GraphicsPipelineDesc(
        name, "graphics", sets, ranges, line, vertex, fragment, tuple(vbs), tuple(vas),
        _enum(ctx, t, "topology", enums.TOPOLOGIES, line, name, "triangle_list"), counts[0], color, depth, stencil,
        tuple(blend), dyn,
        _enum(ctx, t, "cull_mode", enums.CULL_MODES, line, name, "back"),
        _enum(ctx, t, "front_face", enums.FRONT_FACES, line, name, "counter_clockwise"),
        _enum(ctx, t, "polygon_mode", enums.POLYGON_MODES, line, name, "fill"),
        _typed(ctx, t, "depth_test", (bool,), line, name, depth != "undefined"),
        _typed(ctx, t, "depth_write", (bool,), line, name, depth != "undefined"),
        _enum(ctx, t, "depth_compare_op", enums.COMPARE_OPS, line, name, "greater_or_equal"), bias)
    return _expand(base, counts if sample_set else None)


def _samples(ctx: _Ctx, t: dict[str, Any], line: int | None, name: str) -> tuple[list[int], bool]:
    """``samples = 4`` or a set ``samples = [1, 4, 8]``: (counts, whether it is a set)."""
    v = _typed(ctx, t, "samples", (int, list), line, name, 1)
    counts = v if isinstance(v, list) else [v]
    sl = ctx.key_line("samples", line)
    if not counts:
        raise ctx.error("a sample-count set cannot be empty", sl, name, "samples")
    for n in counts:
        if not isinstance(n, int) or isinstance(n, bool):
            raise ctx.error(f"sample counts are integers, not {_tname(n)}", sl, name, "samples")
        if n not in SAMPLE_COUNTS:
            raise ctx.error(f"sample count {n} is not a power of two (1, 2, 4, 8, 16, 32 or 64)", sl, name,
                            "samples")
    if len(set(counts)) != len(counts):
        raise ctx.error(f"sample count {next(n for n in counts if counts.count(n) > 1)} is listed twice", sl,
                        name, "samples")
    return counts, isinstance(v, list)


def _expand(p: GraphicsPipelineDesc, counts: list[int] | None) -> list[GraphicsPipelineDesc]:
    """One pipeline per sample count of a set (``NAME@4x``) and per swapchain
    format (``NAME@b8g8r8a8_srgb``; both: ``NAME@4x@b8g8r8a8_srgb``). Each
    requires what it was expanded for, so a device without it skips it."""
    out = [p]
    if counts is not None:
        out = []
        for n in counts:
            keys = [f"samples:{kind}:{n}" for kind, on in
                    (("color", bool(p.color_formats)), ("depth", p.depth_format != "undefined"),
                     ("stencil", p.stencil_format != "undefined")) if on and n > 1]
            out.append(dataclasses.replace(p, name=f"{p.name}@{n}x", samples=n, requires=p.requires + tuple(keys)))
    if "swapchain" in p.color_formats:
        i = p.color_formats.index("swapchain")
        out = [dataclasses.replace(q, name=f"{q.name}@{fmt}",
                                   color_formats=q.color_formats[:i] + (fmt,) + q.color_formats[i + 1:],
                                   requires=q.requires + (f"format:color:{fmt}",))
               for q in out for fmt in SWAPCHAIN_FORMATS]
    return out


def _depth_bias(ctx: _Ctx, t: dict[str, Any], line: int | None, name: str) -> DepthBias | None:
    """``depth_bias = true`` or ``{ constant = .., slope = .., clamp = .. }``: enable depth bias (shadow
    passes); absent or false: disabled, whatever the dynamic states say."""
    v = _typed(ctx, t, "depth_bias", (bool, dict), line, name, False)
    if v is False:
        return None
    if v is True:
        return DepthBias()
    bl = ctx.key_line("depth_bias", line)
    _check_keys(ctx, v, DEPTH_BIAS_KEYS, bl, name, "depth_bias")
    return DepthBias(*(float(_typed(ctx, v, k, (int, float), bl, name, 0.0)) for k in DEPTH_BIAS_KEYS))


def _compute(ctx: _Ctx, t: dict[str, Any], line: int | None, name: str, layouts: dict[str, SetLayoutDesc]) -> ComputePipelineDesc:
    _check_keys(ctx, t, COMPUTE_KEYS, line, name, "a compute pipeline")
    sets, ranges = _common(ctx, t, line, name, layouts)
    if "shader" not in t:
        raise ctx.error("missing required key 'shader' (the compute shader)", line, name)
    shader = _shader(ctx, t["shader"], "shader", line, name, (ShaderStage.COMPUTE,))
    spec = []
    for k, v in _typed(ctx, t, "specialization", (dict,), line, name, {}).items():
        sl = ctx.key_line("specialization", line)
        if not k.isdigit() or int(k) > MAX_U32:
            raise ctx.error(f"specialization constant ids are unsigned integers, not '{k}'", sl, name,
                            "specialization")
        if isinstance(v, bool) or isinstance(v, int):
            if not isinstance(v, bool) and not -2**31 <= v <= MAX_U32:
                raise ctx.error(f"constant {k} = {v} does not fit 32 bits", sl, name, "specialization")
        elif isinstance(v, float):
            if not math.isfinite(v):
                raise ctx.error(f"constant {k} must be a finite number, not {v}", sl, name, "specialization")
        else:
            raise ctx.error(f"constant {k} must be an integer, number or boolean, not {_tname(v)}", sl, name,
                            "specialization")
        spec.append((int(k), v))
    return ComputePipelineDesc(name, "compute", sets, ranges, line, shader, tuple(sorted(spec)))


def _rt(ctx: _Ctx, t: dict[str, Any], line: int | None, name: str, layouts: dict[str, SetLayoutDesc]) -> RTPipelineDesc:
    _check_keys(ctx, t, RT_KEYS, line, name, "a ray tracing pipeline")
    sets, ranges = _common(ctx, t, line, name, layouts)
    if "raygen" not in t:
        raise ctx.error("a ray tracing pipeline needs a 'raygen' shader", line, name, "raygen",
                        hint='add raygen = "path/to/shader.rgen"')
    raygen = _shader(ctx, t["raygen"], "raygen", line, name, (ShaderStage.RAYGEN,))
    miss_raw = _typed(ctx, t, "miss", (list,), line, name, [])
    miss = tuple(_shader(ctx, m, "miss", line, name, (ShaderStage.MISS,)) for m in miss_raw)
    groups = []
    for g in _tables(ctx, t, "hit_groups", line, name):
        gl = ctx.key_line("hit_groups", line)
        _check_keys(ctx, g, HIT_KEYS, gl, name, "a hit group")
        if not g:
            raise ctx.error("a hit group needs closest_hit, any_hit or intersection", gl, name, "hit_groups")
        groups.append(HitGroup(
            _shader(ctx, g["closest_hit"], "closest_hit", gl, name, (ShaderStage.CLOSEST_HIT,)) if "closest_hit" in g else None,
            _shader(ctx, g["any_hit"], "any_hit", gl, name, (ShaderStage.ANY_HIT,)) if "any_hit" in g else None,
            _shader(ctx, g["intersection"], "intersection", gl, name, (ShaderStage.INTERSECTION,)) if "intersection" in g else None))
    callables = tuple(_shader(ctx, c, "callable", line, name, (ShaderStage.CALLABLE,))
                      for c in _typed(ctx, t, "callable", (list,), line, name, []))
    depth = _uint(ctx, t, "max_recursion_depth", line, name, 1, minimum=0)   # the device's limit decides
    return RTPipelineDesc(name, "ray_tracing", sets, ranges, line, raygen, miss, tuple(groups), callables, depth)


# a builder returns one pipeline, or the expansions of one table (graphics)
BUILDERS: dict[str, Callable[..., PipelineDesc | list[GraphicsPipelineDesc]]] = {
    "graphics": _graphics, "compute": _compute, "ray_tracing": _rt}


Template = tuple[dict[str, Any], list[tuple[str, int]]]   # merged keys, (name, line) nearest first


def _templates(ctx: _Ctx, data: dict[str, Any]) -> dict[str, Template]:
    """``[templates.NAME]``: keys shared by the pipelines (and templates) that
    say ``extends = "NAME"``; the extending table's own keys win."""
    raw = data.get("templates", {})
    if not isinstance(raw, dict):
        raise ctx.error(f"'templates' must be a table of named templates, not {_tname(raw)}",
                        ctx.key_line("templates", 1))
    lines: dict[str, int] = {}
    for name, table in raw.items():
        line = ctx.header_line(f"templates.{name}", 0) or ctx.key_line(name, 1) or 1
        if not isinstance(table, dict):
            raise ctx.error(f"template '{name}' must be a table, not {_tname(table)}", line)
        if "name" in table:
            raise ctx.error(f"template '{name}' cannot set 'name'", ctx.key_line("name", line),
                            hint="templates hold shared keys; each pipeline names itself")
        lines[name] = line
    out: dict[str, Template] = {}

    def resolve(name: str, chain: tuple[str, ...]) -> Template:
        if name in out:
            return out[name]
        table, line = raw[name], lines[name]
        keys = {k: v for k, v in table.items() if k != "extends"}
        origin = [(name, line)]
        if "extends" in table:
            parent = table["extends"]
            if not isinstance(parent, str) or parent not in raw:
                raise ctx.error(f"template '{name}' extends unknown template {parent!r}; "
                                f"{did_you_mean(str(parent), tuple(raw))}", ctx.key_line("extends", line))
            if parent in chain:
                raise ctx.error(f"templates extend each other in a loop: {' -> '.join(chain + (name, parent))}",
                                ctx.key_line("extends", line))
            shared, parents = resolve(parent, chain + (name,))
            keys = {**shared, **keys}
            origin += parents
        out[name] = (keys, origin)
        return out[name]

    for name in raw:
        resolve(name, ())
    return out


def _build(ctx: _Ctx, data: dict[str, Any]) -> PipelineFile:
    _check_keys(ctx, data, TOP_KEYS, 1, None, "the pipelines file")
    layouts = _layouts(ctx, data)
    templates = _templates(ctx, data)
    pipelines: list[PipelineDesc] = []
    names: dict[str, int | None] = {}
    for kind in ("graphics", "compute", "ray_tracing"):
        raw = data.get(kind, [])
        if not isinstance(raw, list):
            raise ctx.error(f"'{kind}' must be an array of tables ([[{kind}]]), not {_tname(raw)}",
                            ctx.key_line(kind, 1))
        for i, t in enumerate(raw):
            line = ctx.header_line(kind, i)
            if not isinstance(t, dict):
                raise ctx.error(f"every [[{kind}]] entry must be a table", line)
            name = t.get("name")
            if not isinstance(name, str) or not name.strip():
                raise ctx.error(f"every [[{kind}]] pipeline needs a non-empty string 'name'", line, key="name")
            if "@" in name:
                raise ctx.error(f"'@' is reserved for expanded names (NAME@4x, NAME@b8g8r8a8_srgb)", line, name,
                                "name")
            if name in names:
                raise ctx.error(f"duplicate pipeline name '{name}' (first at line {names[name]})", line, name,
                                "name", hint="pipeline names must be unique across graphics, compute and ray_tracing")
            names[name] = line
            ctx.templates = []
            if "extends" in t:
                parent = _typed(ctx, t, "extends", (str,), line, name)
                if parent not in templates:
                    raise ctx.error(f"unknown template '{parent}'; "
                                    f"{did_you_mean(parent, tuple(templates)) if templates else 'no templates are declared'}",
                                    ctx.key_line("extends", line), name, "extends")
                shared, ctx.templates = templates[parent]
                t = {**shared, **{k: v for k, v in t.items() if k != "extends"}}   # the pipeline's keys win
            try:
                built = BUILDERS[kind](ctx, t, line, name, layouts)
                requires = _requires(ctx, t, line, name)
            finally:
                ctx.templates = []
            for p in built if isinstance(built, list) else [built]:
                extra = tuple(k for lay in p.layouts for k in lay.requires)
                pipelines.append(dataclasses.replace(p, group=name,
                                                     requires=tuple(dict.fromkeys(requires + extra + p.requires))))
    return PipelineFile(ctx.path.resolve(), layouts, tuple(pipelines))
