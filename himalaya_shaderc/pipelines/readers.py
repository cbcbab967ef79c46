"""Readers of each table kind of pipelines.toml: named layouts, and one
graphics, compute or ray tracing pipeline into its frozen description."""
from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable

from ..config import did_you_mean
from ..stages import ShaderStage
from . import enums
from .model import (BindingDesc, ShaderRef, BlendAttachment, ComputePipelineDesc, DepthBias, GraphicsPipelineDesc, HitGroup,
                    PipelineDesc, PushConstantRange, RTPipelineDesc, SetLayoutDesc, VertexAttribute, VertexBinding)
from .raw import (BINDING_KEYS, BLEND_KEYS, COMPUTE_KEYS, DEPTH_BIAS_KEYS, GRAPHICS_KEYS, HIT_KEYS, LAYOUT_KEYS,
                  MAX_U32, PUSH_KEYS, RT_KEYS, SAMPLE_COUNTS, VA_KEYS, VB_KEYS, Ctx, check_keys,
                  enum, enum_list, read_requires, read_shader, table_list, tname, typed, uint)


def read_layouts(ctx: Ctx, data: dict[str, Any]) -> dict[str, SetLayoutDesc]:
    raw = data.get("layouts", {})
    if not isinstance(raw, dict):
        raise ctx.error(f"'layouts' must be a table of named descriptor set layouts, not {tname(raw)}",
                        ctx.key_line("layouts", 1))
    out = {}
    stage_names = tuple(enums.STAGES)
    for name, table in raw.items():
        line = ctx.header_line(f"layouts.{name}", 0) or ctx.key_line(name, 1)
        if not isinstance(table, dict):
            raise ctx.error(f"layout '{name}' must be a table, not {tname(table)}", line)
        check_keys(ctx, table, LAYOUT_KEYS, line, None, f"layout '{name}'")
        push = typed(ctx, table, "push_descriptor", (bool,), line, None, False)
        requires = read_requires(ctx, table, line, None)
        bindings: list[BindingDesc] = []
        for b in table_list(ctx, table, "bindings", line, None):
            check_keys(ctx, b, BINDING_KEYS, line, None, f"a binding of layout '{name}'")
            num = uint(ctx, b, "binding", line, None)
            what = f"layout '{name}' binding {num}"
            dtype = enum(ctx, b, "type", tuple(enums.DESCRIPTOR_TYPES), line, None)
            count = uint(ctx, b, "count", line, None, 1, maximum=1 << 20)
            stages = enum_list(ctx, b, "stages", stage_names, line, None)
            if not stages:
                raise ctx.error(f"{what}: 'stages' cannot be empty", ctx.key_line("stages", line))
            flags = enum_list(ctx, b, "flags", tuple(enums.BINDING_FLAGS), line, None, [])
            if any(x.binding == num for x in bindings):
                raise ctx.error(f"layout '{name}' declares binding {num} twice", line)
            if push and "update_after_bind" in flags:
                raise ctx.error(f"{what}: a push-descriptor layout cannot use update_after_bind", line)
            if push and dtype in ("uniform_buffer_dynamic", "storage_buffer_dynamic"):
                raise ctx.error(f"{what}: a push-descriptor layout cannot hold dynamic buffers", line)
            bindings.append(BindingDesc(num, dtype, count, stages, flags))
        if bindings:
            top = max(bindings, key=lambda b: b.binding)
            for bd in bindings:
                if "variable_count" in bd.flags and bd is not top:
                    raise ctx.error(f"layout '{name}' binding {bd.binding}: variable_count is only allowed on "
                                    f"the highest binding ({top.binding})", line)
        out[name] = SetLayoutDesc(name, tuple(sorted(bindings, key=lambda b: b.binding)), push, requires)
    return out


def _common(ctx: Ctx, t: dict[str, Any], line: int | None, name: str,
            layouts: dict[str, SetLayoutDesc]) -> tuple[tuple[SetLayoutDesc, ...], tuple[PushConstantRange, ...]]:
    names = typed(ctx, t, "layouts", (list,), line, name, [])
    sets = []
    for n in names:
        if not isinstance(n, str):
            raise ctx.error(f"layouts are named by strings, not {tname(n)}", ctx.key_line("layouts", line),
                            name, "layouts")
        if n not in layouts:
            raise ctx.error(f"unknown layout '{n}'; {did_you_mean(n, tuple(layouts), 'layouts') if layouts else 'no layouts are declared'}",
                            ctx.key_line("layouts", line), name, "layouts")
        sets.append(layouts[n])
    if sum(1 for s in sets if s.push_descriptor) > 1:
        raise ctx.error("at most one push-descriptor set per pipeline", ctx.key_line("layouts", line), name,
                        "layouts")
    ranges = []
    for r in table_list(ctx, t, "push_constants", line, name):
        check_keys(ctx, r, PUSH_KEYS, ctx.key_line("push_constants", line), name, "a push-constant range")
        stages = enum_list(ctx, r, "stages", tuple(enums.STAGES), line, name)
        offset = uint(ctx, r, "offset", line, name, 0)
        size = uint(ctx, r, "size", line, name, minimum=4)
        if offset % 4 or size % 4:
            raise ctx.error(f"push-constant offset {offset} and size {size} must be multiples of 4",
                            ctx.key_line("push_constants", line), name, "push_constants")
        if not stages:
            raise ctx.error("'stages' cannot be empty", ctx.key_line("push_constants", line), name,
                            "push_constants")
        ranges.append(PushConstantRange(stages, offset, size))
    return tuple(sets), tuple(ranges)


def _graphics(ctx: Ctx, t: dict[str, Any], line: int | None, name: str,
              layouts: dict[str, SetLayoutDesc]) -> list[GraphicsPipelineDesc]:
    check_keys(ctx, t, GRAPHICS_KEYS, line, name, "a graphics pipeline")
    sets, ranges = _common(ctx, t, line, name, layouts)
    stages = _raster_stages(ctx, t, line, name)
    vertex, fragment = stages["vertex"], stages["fragment"]
    if stages["mesh"] is not None:
        for key in ("vertex_bindings", "vertex_attributes", "topology"):
            if key in t:
                raise ctx.error(f"a mesh pipeline has no vertex input: remove '{key}'", ctx.key_line(key, line),
                                name, key, hint="the mesh shader writes its own vertices and primitives")
    formats = enums.format_names()
    vbs, vas = _vertex_input(ctx, t, line, name, formats)
    counts, sample_set = _samples(ctx, t, line, name)
    color, depth, stencil = _attachments(ctx, t, line, name, formats)
    blend = _blend(ctx, t, line, name, color)
    dyn = enum_list(ctx, t, "dynamic_states", enums.DYNAMIC_STATES, line, name, list(enums.DEFAULT_DYNAMIC_STATES))
    bias = _depth_bias(ctx, t, line, name)
    notes = []
    if "dynamic_states" in t and "depth_bias" in dyn and "depth_bias" not in t and "depth_bias_enable" not in dyn:
        # older files enabled the bias by listing its dynamic state
        notes.append(("dynamic_states", "dynamic_states lists depth_bias, but the pipeline does not set depth_bias: "
                      "depthBiasEnable is false and the bias the command buffer sets is ignored; write "
                      "depth_bias = true to enable it (or list depth_bias_enable to set it per draw)"))
    topology = enum(ctx, t, "topology", enums.TOPOLOGIES, line, name,
                    "patch_list" if stages["tess_control"] else "triangle_list")
    points = _patch_control_points(ctx, t, line, name, stages, topology, dyn)
    if stages["mesh"] is not None:
        for d in dyn:
            if d in MESH_FORBIDDEN_DYNAMIC:
                raise ctx.error(f"a mesh pipeline has no vertex input: dynamic state '{d}' is not allowed",
                                ctx.key_line("dynamic_states", line), name, "dynamic_states")
    base = GraphicsPipelineDesc(
        name, "graphics", sets, ranges, line, vertex, fragment, vbs, vas,
        topology, counts[0], color, depth, stencil, blend, dyn,
        enum(ctx, t, "cull_mode", enums.CULL_MODES, line, name, "back"),
        enum(ctx, t, "front_face", enums.FRONT_FACES, line, name, "counter_clockwise"),
        enum(ctx, t, "polygon_mode", enums.POLYGON_MODES, line, name, "fill"),
        typed(ctx, t, "depth_test", (bool,), line, name, depth != "undefined"),
        typed(ctx, t, "depth_write", (bool,), line, name, depth != "undefined"),
        enum(ctx, t, "depth_compare_op", enums.COMPARE_OPS, line, name, "greater_or_equal"), bias,
        stages["tess_control"], stages["tess_evaluation"], stages["geometry"], stages["task"], stages["mesh"],
        points, _stage_constants(ctx, t, line, name, tuple(k for k, s in stages.items() if s is not None)))
    return _expand(dataclasses.replace(base, notes=tuple(notes)), counts if sample_set else None,
                   ctx.swapchain_formats)


# VUID-VkGraphicsPipelineCreateInfo-pDynamicStates-07065/07066/07067: vertex input state with a mesh shader
MESH_FORBIDDEN_DYNAMIC = ("vertex_input", "vertex_input_binding_stride", "primitive_topology",
                          "primitive_restart_enable", "patch_control_points")
# graphics shader key -> its stage; the pre-rasterization keys in pipeline order
RASTER_STAGES = {"task": ShaderStage.TASK, "mesh": ShaderStage.MESH, "vertex": ShaderStage.VERTEX,
                 "tess_control": ShaderStage.TESS_CONTROL, "tess_evaluation": ShaderStage.TESS_EVALUATION,
                 "geometry": ShaderStage.GEOMETRY, "fragment": ShaderStage.FRAGMENT}


def _raster_stages(ctx: Ctx, t: dict[str, Any], line: int | None, name: str) -> dict[str, ShaderRef | None]:
    """The shaders of a graphics pipeline by key, in the combinations Vulkan
    allows: a vertex shader (tessellation control and evaluation together,
    geometry optional) or a mesh shader (task optional), never both."""
    out = {key: read_shader(ctx, t[key], key, line, name, (stage,)) if key in t else None
           for key, stage in RASTER_STAGES.items()}
    if out["mesh"] is not None:
        for key in ("vertex", "tess_control", "tess_evaluation", "geometry"):
            if out[key] is not None:
                raise ctx.error(f"a mesh pipeline cannot have a '{key}' shader: the mesh shader replaces the "
                                "vertex, tessellation and geometry stages", ctx.key_line(key, line), name, key)
    elif out["task"] is not None:
        raise ctx.error("a task shader needs a 'mesh' shader beside it", ctx.key_line("task", line), name, "task",
                        hint='add mesh = "path/to/shader.mesh"')
    elif out["vertex"] is None:
        raise ctx.error("missing required key 'vertex' (the vertex shader), or 'mesh' for a mesh pipeline",
                        line, name)
    for have, need in (("tess_evaluation", "tess_control"), ("tess_control", "tess_evaluation")):
        if out[have] is not None and out[need] is None:
            raise ctx.error(f"a '{have}' shader needs a '{need}' shader: tessellation uses both",
                            ctx.key_line(have, line), name, have)
    return out


def _patch_control_points(ctx: Ctx, t: dict[str, Any], line: int | None, name: str,
                          stages: dict[str, ShaderRef | None], topology: str, dyn: tuple[str, ...]) -> int:
    """``patch_control_points``: the vertices of each patch, for tessellation
    only; with the patch_control_points dynamic state the command buffer sets
    it instead (the static value is then ignored)."""
    tess = stages["tess_control"] is not None
    if tess and topology != "patch_list":
        raise ctx.error(f"a tessellation pipeline draws patches: topology must be 'patch_list', not '{topology}'",
                        ctx.key_line("topology", line), name, "topology")
    if not tess and topology == "patch_list":
        raise ctx.error("topology 'patch_list' needs tessellation shaders (tess_control and tess_evaluation)",
                        ctx.key_line("topology", line), name, "topology")
    if not tess:
        if "patch_control_points" in t:
            raise ctx.error("'patch_control_points' is for tessellation pipelines only",
                            ctx.key_line("patch_control_points", line), name, "patch_control_points")
        return 0
    if "patch_control_points" not in t and "patch_control_points" not in dyn:
        raise ctx.error("a tessellation pipeline needs 'patch_control_points' (the vertices of each patch), or "
                        "the patch_control_points dynamic state", line, name, "patch_control_points",
                        hint="patch_control_points = 3 for triangle patches")
    # 0: set by the command buffer only
    return uint(ctx, t, "patch_control_points", line, name, 0, minimum=1) if "patch_control_points" in t else 0


def _vertex_input(ctx: Ctx, t: dict[str, Any], line: int | None, name: str, formats: tuple[str, ...]
                  ) -> tuple[tuple[VertexBinding, ...], tuple[VertexAttribute, ...]]:
    """``vertex_bindings`` and ``vertex_attributes``; each attribute names a declared binding."""
    vbs: list[VertexBinding] = []
    for b in table_list(ctx, t, "vertex_bindings", line, name):
        check_keys(ctx, b, VB_KEYS, ctx.key_line("vertex_bindings", line), name, "a vertex binding")
        vb = VertexBinding(uint(ctx, b, "binding", line, name), uint(ctx, b, "stride", line, name),
                           enum(ctx, b, "input_rate", enums.INPUT_RATES, line, name, "vertex"))
        if any(x.binding == vb.binding for x in vbs):
            raise ctx.error(f"vertex binding {vb.binding} declared twice", ctx.key_line("vertex_bindings", line),
                            name, "vertex_bindings")
        vbs.append(vb)
    vas: list[VertexAttribute] = []
    for a in table_list(ctx, t, "vertex_attributes", line, name):
        check_keys(ctx, a, VA_KEYS, ctx.key_line("vertex_attributes", line), name, "a vertex attribute")
        va = VertexAttribute(uint(ctx, a, "location", line, name), uint(ctx, a, "binding", line, name, 0),
                             enum(ctx, a, "format", formats, line, name), uint(ctx, a, "offset", line, name, 0))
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
    return tuple(vbs), tuple(vas)


def _attachments(ctx: Ctx, t: dict[str, Any], line: int | None, name: str,
                 formats: tuple[str, ...]) -> tuple[tuple[str, ...], str, str]:
    """(color_formats, depth_format, stencil_format) of dynamic rendering."""
    # one entry per attachment: a G-buffer often has several of one format
    color = enum_list(ctx, t, "color_formats", formats + ("swapchain",), line, name, [], unique=False)
    if color.count("swapchain") > 1:
        raise ctx.error("'swapchain' can stand for one attachment only", ctx.key_line("color_formats", line),
                        name, "color_formats")
    if "undefined" in color:
        raise ctx.error("a colour attachment format cannot be 'undefined'", ctx.key_line("color_formats", line),
                        name, "color_formats")
    depth = enum(ctx, t, "depth_format", formats, line, name, "undefined")
    stencil = enum(ctx, t, "stencil_format", formats, line, name, "undefined")
    if depth != "undefined" and depth not in enums.DEPTH_FORMATS:
        raise ctx.error(f"'{depth}' is not a depth format", ctx.key_line("depth_format", line), name, "depth_format")
    if stencil != "undefined" and stencil not in enums.STENCIL_FORMATS:
        raise ctx.error(f"'{stencil}' is not a stencil format", ctx.key_line("stencil_format", line), name,
                        "stencil_format")
    return color, depth, stencil


def _blend(ctx: Ctx, t: dict[str, Any], line: int | None, name: str,
           color: tuple[str, ...]) -> tuple[BlendAttachment, ...]:
    """``blend``: one state per colour attachment; absent, blending is off for each."""
    blend = []
    for b in table_list(ctx, t, "blend", line, name):
        bl = ctx.key_line("blend", line)
        check_keys(ctx, b, BLEND_KEYS, bl, name, "a blend attachment")
        mask = typed(ctx, b, "write_mask", (str,), bl, name, "rgba")
        if not mask or any(c not in "rgba" for c in mask.lower()) or len(set(mask.lower())) != len(mask):
            raise ctx.error(f"write_mask '{mask}' must be letters from 'rgba', each once", bl, name, "write_mask")
        blend.append(BlendAttachment(
            typed(ctx, b, "enable", (bool,), bl, name, False),
            enum(ctx, b, "src_color", enums.BLEND_FACTORS, bl, name, "one"),
            enum(ctx, b, "dst_color", enums.BLEND_FACTORS, bl, name, "zero"),
            enum(ctx, b, "color_op", enums.BLEND_OPS, bl, name, "add"),
            enum(ctx, b, "src_alpha", enums.BLEND_FACTORS, bl, name, "one"),
            enum(ctx, b, "dst_alpha", enums.BLEND_FACTORS, bl, name, "zero"),
            enum(ctx, b, "alpha_op", enums.BLEND_OPS, bl, name, "add"), mask.lower()))
    if not blend:
        blend = [BlendAttachment() for _ in color]
    return tuple(blend)


def _samples(ctx: Ctx, t: dict[str, Any], line: int | None, name: str) -> tuple[list[int], bool]:
    """``samples = 4`` or a set ``samples = [1, 4, 8]``: (counts, whether it is a set)."""
    v = typed(ctx, t, "samples", (int, list), line, name, 1)
    counts = v if isinstance(v, list) else [v]
    sl = ctx.key_line("samples", line)
    if not counts:
        raise ctx.error("a sample-count set cannot be empty", sl, name, "samples")
    for n in counts:
        if not isinstance(n, int) or isinstance(n, bool):
            raise ctx.error(f"sample counts are integers, not {tname(n)}", sl, name, "samples")
        if n not in SAMPLE_COUNTS:
            raise ctx.error(f"sample count {n} is not a power of two (1, 2, 4, 8, 16, 32 or 64)", sl, name,
                            "samples")
    if len(set(counts)) != len(counts):
        raise ctx.error(f"sample count {next(n for n in counts if counts.count(n) > 1)} is listed twice", sl,
                        name, "samples")
    return counts, isinstance(v, list)


def _expand(p: GraphicsPipelineDesc, counts: list[int] | None, formats: tuple[str, ...]) -> list[GraphicsPipelineDesc]:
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
               for q in out for fmt in formats]
    return out


def _depth_bias(ctx: Ctx, t: dict[str, Any], line: int | None, name: str) -> DepthBias | None:
    """``depth_bias = true`` or ``{ constant = .., slope = .., clamp = .. }``: enable depth bias (shadow
    passes); absent or false: disabled, whatever the dynamic states say."""
    v = typed(ctx, t, "depth_bias", (bool, dict), line, name, False)
    if v is False:
        return None
    if v is True:
        return DepthBias()
    bl = ctx.key_line("depth_bias", line)
    check_keys(ctx, v, DEPTH_BIAS_KEYS, bl, name, "depth_bias")
    return DepthBias(*(float(typed(ctx, v, k, (int, float), bl, name, 0.0)) for k in DEPTH_BIAS_KEYS))


def _compute(ctx: Ctx, t: dict[str, Any], line: int | None, name: str, layouts: dict[str, SetLayoutDesc]) -> ComputePipelineDesc:
    check_keys(ctx, t, COMPUTE_KEYS, line, name, "a compute pipeline")
    sets, ranges = _common(ctx, t, line, name, layouts)
    if "shader" not in t:
        raise ctx.error("missing required key 'shader' (the compute shader)", line, name)
    shader = read_shader(ctx, t["shader"], "shader", line, name, (ShaderStage.COMPUTE,))
    spec = _constants(ctx, typed(ctx, t, "specialization", (dict,), line, name, {}), line, name)
    return ComputePipelineDesc(name, "compute", sets, ranges, line, shader, spec)


def _constants(ctx: Ctx, table: dict[str, Any], line: int | None, name: str) -> tuple[tuple[int, Any], ...]:
    """``{ 0 = 3, 1 = 2.5, 2 = true }``: specialization constants by id."""
    spec = []
    sl = ctx.key_line("specialization", line)
    for k, v in table.items():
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
            raise ctx.error(f"constant {k} must be an integer, number or boolean, not {tname(v)}", sl, name,
                            "specialization")
        spec.append((int(k), v))
    return tuple(sorted(spec))


def _stage_constants(ctx: Ctx, t: dict[str, Any], line: int | None, name: str,
                     stages: tuple[str, ...]) -> tuple[tuple[str, tuple[tuple[int, Any], ...]], ...]:
    """A graphics pipeline's ``specialization = { fragment = { 0 = 3 } }``:
    each stage's constants, for the stages the pipeline has."""
    out = []
    for stage, table in typed(ctx, t, "specialization", (dict,), line, name, {}).items():
        if stage not in stages:
            raise ctx.error(f"'{stage}' is not a stage of this pipeline; {did_you_mean(stage, stages, 'stages')}",
                            ctx.key_line("specialization", line), name, "specialization",
                            hint="write specialization = { fragment = { 0 = 3 } }: constants by stage, then id")
        if not isinstance(table, dict):
            raise ctx.error(f"the {stage} stage's constants must be a table {{ id = value }}, not {tname(table)}",
                            ctx.key_line("specialization", line), name, "specialization")
        out.append((stage, _constants(ctx, table, line, name)))
    return tuple(sorted(out))


def _rt(ctx: Ctx, t: dict[str, Any], line: int | None, name: str, layouts: dict[str, SetLayoutDesc]) -> RTPipelineDesc:
    check_keys(ctx, t, RT_KEYS, line, name, "a ray tracing pipeline")
    sets, ranges = _common(ctx, t, line, name, layouts)
    if "raygen" not in t:
        raise ctx.error("a ray tracing pipeline needs a 'raygen' shader", line, name, "raygen",
                        hint='add raygen = "path/to/shader.rgen"')
    raygen = read_shader(ctx, t["raygen"], "raygen", line, name, (ShaderStage.RAYGEN,))
    miss_raw = typed(ctx, t, "miss", (list,), line, name, [])
    miss = tuple(read_shader(ctx, m, "miss", line, name, (ShaderStage.MISS,)) for m in miss_raw)
    groups = []
    for g in table_list(ctx, t, "hit_groups", line, name):
        gl = ctx.key_line("hit_groups", line)
        check_keys(ctx, g, HIT_KEYS, gl, name, "a hit group")
        if not g:
            raise ctx.error("a hit group needs closest_hit, any_hit or intersection", gl, name, "hit_groups")
        groups.append(HitGroup(
            read_shader(ctx, g["closest_hit"], "closest_hit", gl, name, (ShaderStage.CLOSEST_HIT,)) if "closest_hit" in g else None,
            read_shader(ctx, g["any_hit"], "any_hit", gl, name, (ShaderStage.ANY_HIT,)) if "any_hit" in g else None,
            read_shader(ctx, g["intersection"], "intersection", gl, name, (ShaderStage.INTERSECTION,)) if "intersection" in g else None))
    callables = tuple(read_shader(ctx, c, "callable", line, name, (ShaderStage.CALLABLE,))
                      for c in typed(ctx, t, "callable", (list,), line, name, []))
    depth = uint(ctx, t, "max_recursion_depth", line, name, 1, minimum=0)   # the device's limit decides
    return RTPipelineDesc(name, "ray_tracing", sets, ranges, line, raygen, miss, tuple(groups), callables, depth)


# a builder returns one pipeline, or the expansions of one table (graphics)
BUILDERS: dict[str, Callable[..., PipelineDesc | list[GraphicsPipelineDesc]]] = {
    "graphics": _graphics, "compute": _compute, "ray_tracing": _rt}
