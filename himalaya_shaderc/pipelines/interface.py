"""The reflection check: what each shader uses against what the pipeline
declares, before any driver sees it.

The layer catches most of these too (and is still asked), but names them by
VUID; this check names the shader, the set, the binding, what the shader
uses and what the layout says.
"""
from __future__ import annotations

import re
from typing import NamedTuple

from . import enums
from .reflect import InterfaceVar, Reflection
from .model import GraphicsPipelineDesc, PipelineDesc, RTPipelineDesc, ShaderRef
from .spirv import ShaderCall


def shader_key(p: PipelineDesc, s: ShaderRef) -> str:
    """The TOML key of pipeline ``p`` that names shader ``s``."""
    if isinstance(p, RTPipelineDesc):
        return ("raygen" if s == p.raygen else "miss" if s in p.miss else "callable" if s in p.callable
                else "hit_groups")
    if isinstance(p, GraphicsPipelineDesc):
        return enums.STAGE_OF_EXT[s.stage.value]
    return "shader"


def stage_visible(stages: tuple[str, ...], stage: str) -> bool:
    return (stage in stages or "all" in stages
            or ("all_graphics" in stages and stage in enums.GRAPHICS_STAGES)
            or ("all_ray_tracing" in stages and stage in enums.RT_STAGES))


def format_class(fmt: str) -> str:
    """float | int | uint | double for a vertex or attachment format."""
    if fmt.startswith("r64") and fmt.endswith("sfloat"):
        return "double"
    if "_uint" in fmt:
        return "uint"
    if "_sint" in fmt:
        return "int"
    return "float"


def format_components(fmt: str) -> int:
    """Components of an uncompressed format: r32g32_sfloat 2, a2b10g10r10_unorm_pack32 4."""
    return len(re.findall(r"[rgba]\d+", fmt.split("_", 1)[0]))


def format_bytes(fmt: str) -> int:
    """Bytes of one element of an uncompressed format (r32g32_sfloat: 8)."""
    m = re.search(r"_pack(\d+)$", fmt)
    if m:
        return int(m.group(1)) // 8
    return sum(int(b) for b in re.findall(r"[rgbadsx](\d+)", fmt.split("_", 1)[0])) // 8


def _covered(first: int, end: int, ranges: list[tuple[int, int]]) -> bool:
    pos = first
    for a, b in sorted(ranges):
        if a <= pos < b:
            pos = b
        if pos >= end:
            return True
    return pos >= end


class Finding(NamedTuple):
    severity: str      # error: invalid usage, never created; warning, info: legal, reported with the result
    message: str
    key: str           # the pipeline's TOML key it concerns (layouts, miss, color_formats, ...)


def check_interfaces(p: PipelineDesc, refl: dict[str, Reflection]) -> list[Finding]:
    """Every mismatch between pipeline ``p`` and its shaders' reflections,
    and what Vulkan accepts but ignores (warnings, notes)."""
    errors: list[tuple[str, str]] = []     # (message, key)
    notes: list[Finding] = []
    for s in p.shaders():
        r = refl[s.variant]
        stage = enums.STAGE_OF_EXT[s.stage.value]
        for res in r.resources:
            where = f"{s.rel}: set {res.set} binding {res.binding}"
            uses = res.kinds[0]
            if res.set >= len(p.layouts):
                names = ", ".join(f"{i}={lay.name}" for i, lay in enumerate(p.layouts)) or "none"
                errors.append((f"{where}: the shader uses a {uses}, but the pipeline declares only "
                               f"{len(p.layouts)} set(s) ({names})", "layouts"))
                continue
            layout = p.layouts[res.set]
            b = layout.binding(res.binding)
            if b is None:
                errors.append((f"{where}: the shader uses a {uses}, but layout '{layout.name}' (set {res.set}) "
                               f"has no binding {res.binding}", "layouts"))
                continue
            if b.type not in res.kinds:
                errors.append((f"{where}: the shader uses a {uses}, but layout '{layout.name}' declares "
                               f"{b.type}", "layouts"))
            if b.count == 0:
                # a binding of count 0 reserves the number; no shader may access it
                errors.append((f"{where}: the shader uses a {uses}, but layout '{layout.name}' declares "
                               f"count 0, which the shader cannot access", "layouts"))
            elif res.count > b.count:
                errors.append((f"{where}: the shader declares an array of {res.count}, but layout "
                               f"'{layout.name}' declares count {b.count}", "layouts"))
            if not stage_visible(b.stages, stage):
                errors.append((f"{where}: layout '{layout.name}' makes this binding visible to "
                               f"{', '.join(b.stages)}, not to the {stage} stage that uses it", "layouts"))
        push = _push_constants(p, s.rel, stage, r)
        if push:
            errors.append((push, "push_constants"))
        notes += _specialization(s, r, dict(p.specialization_of(stage)), errors)
    if isinstance(p, GraphicsPipelineDesc):
        errors += _graphics(p, refl, notes)
    if isinstance(p, RTPipelineDesc):
        errors += _shader_indices(p, refl)
        errors += [(e, "max_recursion_depth") for e in _recursion(p, refl)]
    notes += [Finding("warning", text, key) for key, text in p.notes]
    return [Finding("error", e, k) for e, k in errors] + notes


def _push_constants(p: PipelineDesc, rel: str, stage: str, r: Reflection) -> str | None:
    """One message for what ``stage`` reads outside the ranges visible to
    it, giving the range to add; None when every member read is covered."""
    mine = [(pc.offset, pc.offset + pc.size) for pc in p.push_constants if stage_visible(pc.stages, stage)]
    missing = [m for m in r.push_constants if not _covered(m.offset, m.end, mine)]
    if not missing:
        return None
    first, end = min(m.offset for m in missing), max(m.end for m in missing)
    # the bytes no range of this stage covers, from the first member missed to the last
    start = max([b for a, b in mine if a <= first < b] + [first])
    reads = missing[0].label if len(missing) == 1 else "push constants"
    have = (f"the pipeline's push-constant ranges for {stage} cover {', '.join(f'{a}..{b}' for a, b in mine)}"
            if mine else f"no push-constant range includes {stage}")
    return (f"{rel}: the {stage} stage reads {reads} at bytes {first}..{end}, but {have}: add "
            f'{{ stages = ["{stage}"], offset = {start}, size = {end - start} }}')


def _specialization(s: ShaderRef, r: Reflection, given: dict[int, int | float | bool],
                    errors: list[tuple[str, str]]) -> list[Finding]:
    """The stage's specialization entries against the constants its shader declares."""
    notes = []
    declared = dict(r.spec_constants)
    for cid, v in sorted(given.items()):
        if cid not in declared:
            ids = ", ".join(str(i) for i in sorted(declared)) or "none"
            notes.append(Finding("warning", f"{s.rel}: specialization constant {cid} is not declared by the "
                                            f"shader (it declares ids: {ids}): Vulkan ignores it", "specialization"))
            continue
        t = declared[cid]
        if isinstance(v, bool) != (t == "bool") or (isinstance(v, float) and t not in ("float", "double")):
            errors.append((f"{s.rel}: specialization constant {cid} is a {t} in the shader, but the pipeline "
                           f"gives {v!r}", "specialization"))
    return notes


def _shader_indices(p: RTPipelineDesc, refl: dict[str, Reflection]) -> list[tuple[str, str]]:
    """A constant miss or callable index past its list reads past the
    shader binding table's region at trace time."""
    out = []
    for s in p.shaders():
        for call in refl[s.variant].calls:
            key, i, shaders = (("miss", call.miss_index, p.miss) if call.kind == "trace"
                               else ("callable", call.callable_index, p.callable))
            if (i is None and shaders) or (i is not None and i < len(shaders)):
                continue
            listed = (f"{len(shaders)} shader(s) ({', '.join(f'{n} = {x.rel}' for n, x in enumerate(shaders))})"
                      if shaders else "no shader")
            index = f"{key} index {i}" if i is not None else f"a {key} index"
            msg = f"{s.rel}: {CALL_NAMES[call.kind]} uses {index}, but {key} lists {listed}"
            if (msg, key) not in out:
                out.append((msg, key))
    return out


CALL_NAMES = {"trace": "traceRayEXT", "callable": "executeCallableEXT"}
Chain = list[tuple[ShaderRef, str]]   # (shader, the call it makes to reach the next one)


def _targets(p: RTPipelineDesc, call: ShaderCall) -> list[ShaderRef]:
    """The shaders a call may invoke that can make calls of their own
    (closest-hit, miss, callable); any-hit and intersection cannot."""
    if call.kind == "callable":
        i = call.callable_index
        if i is None:
            return list(p.callable)
        return [p.callable[i]] if i < len(p.callable) else []   # past the list: _shader_indices fails it
    i = call.miss_index
    out = list(p.miss) if i is None else [p.miss[i]] if i < len(p.miss) else []
    if not call.skips_closest_hit:
        out += [g.closest_hit for g in p.hit_groups if g.closest_hit is not None]
    return out


def ray_recursion(p: RTPipelineDesc, refl: dict[str, Reflection]) -> tuple[int, Chain]:
    """The recursion depth ``p`` needs: the deepest chain of traceRayEXT and
    executeCallableEXT calls from its raygen shader, and that chain. A
    shader that can reach itself again counts once per chain: how often it
    recurses is the application's logic, which SPIR-V does not show."""
    def deepest(s: ShaderRef, path: frozenset[str]) -> tuple[int, Chain]:
        best: tuple[int, Chain] = (0, [])
        for call in refl[s.variant].calls:
            sub: tuple[int, Chain] = (0, [])
            for target in _targets(p, call):
                if target.variant not in path:
                    d = deepest(target, path | {target.variant})
                    if d[0] > sub[0]:
                        sub = d
            if 1 + sub[0] > best[0]:
                best = (1 + sub[0], [(s, call.kind)] + sub[1])
        return best

    return deepest(p.raygen, frozenset({p.raygen.variant}))


def _recursion(p: RTPipelineDesc, refl: dict[str, Reflection]) -> list[str]:
    need, chain = ray_recursion(p, refl)
    if need <= p.max_recursion_depth:
        return []
    depth = p.max_recursion_depth
    shader, kind = chain[depth]
    # the chain that reaches the failing call, then the deepest one where it goes further
    reach = f" ({' -> '.join(s.rel for s, _ in chain[:depth + 1])})" if depth else ""
    deepest = f" ({' -> '.join(s.rel for s, _ in chain)})" if len(chain) > depth + 1 else ""
    return [f"{shader.rel} calls {CALL_NAMES[kind]} at recursion depth {depth + 1}{reach}, but "
            f"max_recursion_depth is {depth}: the pipeline needs max_recursion_depth = {need}{deepest}"]


def _graphics(p: GraphicsPipelineDesc, refl: dict[str, Reflection], notes: list[Finding]) -> list[tuple[str, str]]:
    errors = []
    if p.vertex is not None:
        vs = refl[p.vertex.variant]
        attrs = {a.location: a for a in p.vertex_attributes}
        for v in vs.inputs:
            a = attrs.get(v.location)
            if a is None:
                errors.append((f"{p.vertex.rel}: vertex input location {v.location} ({v.type}) has no vertex "
                               f"attribute (attributes: {', '.join(str(x) for x in sorted(attrs)) or 'none'})",
                               "vertex_attributes"))
            elif format_class(a.format) != v.base:
                errors.append((f"{p.vertex.rel}: vertex input location {v.location} is {v.type} ({v.base}), but "
                               f"its attribute format {a.format} is {format_class(a.format)}", "vertex_attributes"))
            elif (components(v.type) or 0) > format_components(a.format):
                # legal (Vulkan fills the missing components with 0, and 1 for w), rarely what was meant
                notes.append(Finding("warning", f"{p.vertex.rel}: vertex input location {v.location} is {v.type}, "
                                                f"but its attribute format {a.format} has "
                                                f"{format_components(a.format)} components: the shader reads the "
                                                f"missing ones as 0 (and 1 for w)", "vertex_attributes"))
    strides = {b.binding: b.stride for b in p.vertex_bindings}
    for a in p.vertex_attributes:
        end = a.offset + format_bytes(a.format)
        stride = strides.get(a.binding, 0)
        if stride and end > stride:
            notes.append(Finding("warning", f"vertex attribute {a.location} ({a.format} at offset {a.offset}) ends "
                                            f"at byte {end}, past binding {a.binding}'s stride {stride}: it overlaps "
                                            f"the next vertex", "vertex_attributes"))
    if len(p.blend) != len(p.color_formats):
        errors.append((f"blend lists {len(p.blend)} attachment(s), but color_formats lists "
                       f"{len(p.color_formats)}", "blend"))
    stages = p.pre_raster()
    # each stage reads what the one before it writes (task -> mesh: the payload)
    for a, b in zip(stages, stages[1:]):
        if a is p.task:
            errors += [(e, "mesh") for e in _payload(a, b, refl, notes)]
        else:
            errors += [(e, enums.STAGE_OF_EXT[b.stage.value]) for e in _stage_interface(a, b, refl)]
    errors += _geometry_input(p, refl)
    if p.mesh is not None and p.task is None and dict(refl[p.mesh.variant].limits).get("task_payload"):
        errors.append((f"{p.mesh.rel}: the mesh shader reads a taskPayloadSharedEXT payload, but the pipeline "
                       "has no task shader to write it (add task = \"...\")", "mesh"))
    if p.fragment is not None:
        fs = refl[p.fragment.variant]
        for o in fs.outputs:
            if o.location >= len(p.color_formats):
                notes.append(Finding("warning", f"{p.fragment.rel}: writes colour output location {o.location} "
                                                f"({o.type}), but the pipeline has {len(p.color_formats)} colour "
                                                f"attachment(s): Vulkan discards that write", "color_formats"))
            elif format_class(p.color_formats[o.location]) != _out_class(o):
                # no VUID: the layer warns, and the attachment's values are undefined
                fmt = p.color_formats[o.location]
                notes.append(Finding("warning", f"{p.fragment.rel}: colour output {o.location} is {o.type} "
                                                f"({_out_class(o)}), but attachment format {fmt} is "
                                                f"{format_class(fmt)}: the values written are undefined",
                                     "color_formats"))
        written = {o.location for o in fs.outputs}
        for i, fmt in enumerate(p.color_formats):
            if i not in written:
                notes.append(Finding("info", f"{p.fragment.rel}: colour attachment {i} ({fmt}) is not written "
                                             f"by the shader", "color_formats"))
        errors += [(e, "fragment") for e in _stage_interface(stages[-1], p.fragment, refl)]
    return errors


def _stage_interface(src: ShaderRef, dst: ShaderRef, refl: dict[str, Reflection]) -> list[str]:
    """The inputs of ``dst`` against the outputs of ``src``, the stage before
    it, at each location: the same base type, and an output as wide as its
    input or wider (per-vertex arrays compare by their element type)."""
    errors = []
    what = enums.STAGE_OF_EXT[dst.stage.value]
    outputs = refl[src.variant].outputs
    produced = {v.location: v for v in outputs}
    # components written per location: several outputs may share one (layout(component = N))
    width: dict[int, int] = {}
    for v in outputs:
        width[v.location] = width.get(v.location, 0) + (components(v.type) or 4)
    for i in refl[dst.variant].inputs:
        out = produced.get(i.location)
        if out is None:
            errors.append(f"{dst.rel}: {what} input location {i.location} ({i.type}) is not written "
                          f"by {src.rel}")
        elif out.base != i.base:
            errors.append(f"{dst.rel}: {what} input location {i.location} is {i.type}, but "
                          f"{src.rel} writes {out.type}")
        elif (components(i.type) or 0) > width[i.location]:
            # an output may be wider than its input (the rest is unused), never narrower
            errors.append(f"{dst.rel}: {what} input location {i.location} is {i.type} "
                          f"({components(i.type)} components), but {src.rel} writes {out.type} "
                          f"({width[i.location]}): the {what} shader reads a component nothing writes")
    return errors


# geometry input primitive (spirv.INPUT_PRIMITIVES) -> the topologies it takes (Vulkan spec, "Geometry
# Shader Input Primitives": the input primitive must match the pipeline's topology)
GEOMETRY_TOPOLOGIES = {
    "points": ("point_list",), "lines": ("line_list", "line_strip"),
    "lines_adjacency": ("line_list_with_adjacency", "line_strip_with_adjacency"),
    "triangles": ("triangle_list", "triangle_strip", "triangle_fan"),
    "triangles_adjacency": ("triangle_list_with_adjacency", "triangle_strip_with_adjacency")}


def geometry_input(refl: Reflection) -> str | None:
    """The input primitive a geometry shader's reflection declares."""
    from .spirv import INPUT_PRIMITIVES

    return INPUT_PRIMITIVES.get(dict(refl.limits).get("input_primitive", -1))


def _geometry_input(p: GraphicsPipelineDesc, refl: dict[str, Reflection]) -> list[tuple[str, str]]:
    """A geometry shader's input primitive against what comes before it:
    the primitives the tessellator generates, else ``topology`` (unless the
    topology is dynamic)."""
    if p.geometry is None:
        return []
    prim = geometry_input(refl[p.geometry.variant])
    if prim is None:
        return []
    takes = f"{p.geometry.rel}: the geometry shader takes {prim.replace('_', ' ')} (layout({prim}) in)"
    if p.tess_control is not None and p.tess_evaluation is not None:
        from .spirv import TESS_MODES

        modes = dict(refl[p.tess_control.variant].limits) | dict(refl[p.tess_evaluation.variant].limits)
        made = "points" if modes.get("point_mode") else TESS_MODES.get(modes.get("tess_mode", -1))
        if made is None or made == prim:
            return []
        return [(f"{takes}, but {p.tess_evaluation.rel} generates {made}", "geometry")]
    if "primitive_topology" in p.dynamic_states or p.topology in GEOMETRY_TOPOLOGIES[prim]:
        return []
    want = " or ".join(f"'{t}'" for t in GEOMETRY_TOPOLOGIES[prim])
    return [(f"{takes}, but topology is '{p.topology}': set topology = {want}", "topology")]


def _payload(task: ShaderRef, mesh: ShaderRef, refl: dict[str, Reflection], notes: list[Finding]) -> list[str]:
    """The mesh shader's taskPayloadSharedEXT against the task shader's
    (sizes, members packed without padding). The layer compares neither:
    bytes the mesh shader reads that the task shader never wrote are
    undefined at run time, which fails as a recursion depth below the need
    does; a mesh shader reading less than was written is legal."""
    wrote = dict(refl[task.variant].limits).get("task_payload")
    reads = dict(refl[mesh.variant].limits).get("task_payload")
    if reads is None or wrote == reads:
        return []
    if wrote is None:
        return [f"{mesh.rel}: the mesh shader reads a taskPayloadSharedEXT payload of {reads} bytes, but "
                f"{task.rel} declares none"]
    if reads < wrote:
        notes.append(Finding("warning", f"{mesh.rel}: the mesh shader reads a taskPayloadSharedEXT payload of "
                                        f"{reads} bytes, {task.rel} writes {wrote}: the rest is unused", "mesh"))
        return []
    return [f"{mesh.rel}: the mesh shader reads a taskPayloadSharedEXT payload of {reads} bytes, but "
            f"{task.rel} writes one of {wrote} bytes: declare the same payload in both"]


def components(glsl_type: str) -> int | None:
    """Components of a scalar or vector type (vec3: 3, uint: 1); None for
    matrices, arrays and structs, which this check leaves to the layer."""
    m = re.fullmatch(r"[a-z0-9]*vec([234])", glsl_type)
    if m:
        return int(m.group(1))
    if re.fullmatch(r"float|double|int|uint|bool|u?int(8|16|64)_t|float16_t", glsl_type):
        return 1
    return None


def _out_class(v: InterfaceVar) -> str:
    return "float" if v.base == "double" else v.base
