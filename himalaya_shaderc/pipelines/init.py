"""``pipelines init``: the pipelines.toml text of one pipeline, written from
its shaders' reflections (reflection.py's documents).

- layouts: one per set, bindings merged across stages, each visible to
  the stages that use it (or declare it, when none uses it); a layout of
  the file appended to is reused for set N only where the file binds it at
  set N (its role) or nowhere, and it holds what the set needs;
- push constants: one range over the bytes read, for every stage reading;
- vertex attributes: the inputs packed into binding 0 (none for mesh);
- patch_control_points from the control shader's output vertices; a geometry
  shader's input primitive gives the topology (a list of it);
- colour attachments: one per fragment output;
- ray tracing: the recursion depth (interface.ray_recursion).

Every guessed value (formats from types, patch size, runtime array counts)
carries ``# guess: ...``, the marker the user greps for (docs/pipelines.md).

The TOML is written by hand: its shape is fixed and small, and the file it is
appended to keeps its own text and comments.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

from ..errors import CompileError, ConfigError, UsageError
from .interface import GEOMETRY_TOPOLOGIES, geometry_input
from .model import SetLayoutDesc
from .schema import load_pipeline_file

# fragment output type -> guessed colour attachment format
_COLOR_GUESS = {"float": {1: "r16_sfloat", 2: "r16g16_sfloat", 3: "r8g8b8a8_unorm", 4: "r8g8b8a8_unorm"},
                "int": {1: "r32_sint", 2: "r32g32_sint", 3: "r32g32b32a32_sint", 4: "r32g32b32a32_sint"},
                "uint": {1: "r32_uint", 2: "r32g32_uint", 3: "r32g32b32a32_uint", 4: "r32g32b32a32_uint"}}


@dataclasses.dataclass
class Stage:
    """One shader of the pipeline: its role key in the TOML, its path as the
    TOML writes it, its reflection (reflection.py's entry) and defines."""
    role: str
    path: str
    doc: dict[str, Any]
    defines: tuple[tuple[str, str | None], ...] = ()

    @property
    def ref(self) -> str:
        """The shader as the TOML names it: a path, or a path with defines."""
        if not self.defines:
            return _q(self.path)
        defs = ", ".join(f"{n} = {'true' if v is None else _q(v)}" for n, v in self.defines)
        return f"{{ path = {_q(self.path)}, defines = {{ {defs} }} }}"


@dataclasses.dataclass
class _Binding:
    binding: int
    type: str
    count: int
    runtime: bool
    names: list[str]
    used_by: list[str]
    declared_by: list[str]

    @property
    def stages(self) -> list[str]:
        return self.used_by or self.declared_by


def _merge_sets(stages: list[Stage]) -> dict[int, dict[int, _Binding]]:
    sets: dict[int, dict[int, _Binding]] = {}
    for s in stages:
        stage = s.doc["stage"]
        for b in s.doc["bindings"]:
            slot = sets.setdefault(b["set"], {})
            have = slot.get(b["binding"])
            if have is None:
                have = slot[b["binding"]] = _Binding(b["binding"], b["type"], b["count"], b["runtime_array"],
                                                     [], [], [])
            elif have.type != b["type"]:
                raise UsageError(f"{s.path}: set {b['set']} binding {b['binding']} is a {b['type']}, but another "
                                 f"shader of the pipeline declares a {have.type} there",
                                 hint="give them different bindings, or write this pipeline's layout by hand")
            have.count = max(have.count, b["count"])
            have.runtime = have.runtime or b["runtime_array"]
            if b["name"] and b["name"] not in have.names:
                have.names.append(b["name"])
            if stage not in have.declared_by:
                have.declared_by.append(stage)
            if b["used"] and stage not in have.used_by:
                have.used_by.append(stage)
    return sets


def _fits(layout: SetLayoutDesc, need: dict[int, _Binding]) -> bool:
    """Whether an existing layout serves a set: every binding there, with
    the same type, enough descriptors, visible to the stages that need it."""
    from .interface import stage_visible

    for b in need.values():
        have = layout.binding(b.binding)
        if have is None or have.type != b.type or (not b.runtime and have.count < b.count):
            return False
        if not all(stage_visible(have.stages, st) for st in b.stages):
            return False
    return True


def _q(s: str) -> str:
    return json.dumps(s)


def _list(items: list[str]) -> str:
    return "[" + ", ".join(_q(i) for i in items) + "]"


def _layout_text(name: str, bindings: dict[int, _Binding]) -> str:
    lines = [f"[layouts.{name}]", "bindings = ["]
    for b in sorted(bindings.values(), key=lambda b: b.binding):
        count = "" if b.count == 1 and not b.runtime else f", count = {1 if b.runtime else b.count}"
        note = ", ".join(b.names)
        if b.runtime:    # the literal marker users grep for, as for every guessed value
            note = f"guess: {note}: runtime-sized in the shader, count 1 written"
        if not b.used_by:
            note += " (declared, not used)"
        entry = f"  {{ binding = {b.binding}, type = {_q(b.type)}{count}, stages = {_list(b.stages)} }},"
        lines.append(f"{entry}   # {note}" if note else entry)
    lines.append("]")
    return "\n".join(lines) + "\n"


def _push_ranges(stages: list[Stage]) -> list[tuple[list[str], int, int]]:
    """(stages, offset, size): one range over the bytes any stage reads, for
    all of them: a renderer pushes a shared block with one call."""
    used = [(s.doc["stage"], r) for s in stages if s.doc["push_constants"]
            for r in s.doc["push_constants"]["used_ranges"]]
    if not used:
        return []
    first, end = min(r[0] for _, r in used) // 4 * 4, -(-max(r[1] for _, r in used) // 4) * 4
    return [(list(dict.fromkeys(st for st, _ in used)), first, end - first)]


def _vertex_attributes(vs: Stage) -> tuple[list[str], int]:
    """Lines of vertex_attributes, and the stride of binding 0."""
    from .shader_entry import vertex_format

    lines = []
    offset = 0
    for v in vs.doc["inputs"]:
        fmt = v.get("format")
        if fmt is None:
            col = _matrix_column(v["type"])
            if col is None:
                raise UsageError(f"{vs.path}: vertex input location {v['location']} is a {v['type']}, which has no "
                                 "vertex format", hint="write this pipeline's vertex_attributes by hand")
            cols, vec = col
        else:
            cols, vec = 1, v["type"]
        f = vertex_format(vec)
        assert f is not None
        # an array takes one location per element (a matrix one per column of each)
        parts = [(v["location"] + c, f[0], f[1]) for c in range(cols * _elements(v))]
        for loc, f0, size in parts:
            # the format follows the input's type; the buffer may hold another (r16g16b16a16_snorm for a vec3)
            lines.append(f"  {{ location = {loc}, format = {_q(f0)}, offset = {offset} }},   "
                         f"# guess: {v['name']} ({v['type']})")
            offset += size
    return lines, offset


def _elements(v: dict[str, Any]) -> int:
    """How many elements an interface variable of the reflect document has."""
    n = 1
    for size in v.get("array", []):
        n *= size or 1
    return n


def _matrix_column(glsl_type: str) -> tuple[int, str] | None:
    """(columns, column type) of a float matrix type (mat4, mat3x2, ...)."""
    if not glsl_type.startswith("mat") or not glsl_type[3:4].isdigit():
        return None
    cols = int(glsl_type[3])
    rows = int(glsl_type[5]) if len(glsl_type) == 6 and glsl_type[4] == "x" else cols
    return cols, f"vec{rows}"


def _color_formats(fs: Stage) -> list[tuple[str, str]]:
    """(format, note) for each colour attachment the fragment shader writes."""
    outs = {v["location"] + i: v for v in fs.doc["outputs"] for i in range(_elements(v))}   # an array: one each
    formats = []
    for loc in range(max(outs) + 1 if outs else 0):
        v = outs.get(loc)
        if v is None:
            formats.append(("r8g8b8a8_unorm", f"guess: location {loc} is not written"))
            continue
        n = int(v["type"][-1]) if v["type"][-1].isdigit() else 1
        formats.append((_COLOR_GUESS[v["format_class"]][n], f"guess: from {v['name']} ({v['type']})"))
    return formats


def pipeline_toml(kind: str, name: str, stages: list[Stage], existing: Path | None = None,
                  recursion: tuple[int, str] = (1, ""), patch_points: int = 0, geometry_input: str | None = None) -> str:
    """The TOML text of one pipeline (and the layouts it adds) of kind
    ``graphics``, ``compute`` or ``ray_tracing``. With ``existing`` (a
    pipelines file), its layouts are reused where they fit, and names it
    holds are not taken again. ``recursion``: a ray tracing pipeline's
    depth and the call chain that needs it; ``patch_points``: the
    tessellation control shader's output vertices; ``geometry_input``: the
    geometry shader's input primitive (interface.GEOMETRY_TOPOLOGIES)."""
    layouts: dict[str, SetLayoutDesc] = {}
    if existing is not None:
        file = load_pipeline_file(existing)
        if file.pipeline(name) is not None:
            raise UsageError(f"{existing} already has a pipeline named '{name}'",
                             hint="choose another name, or remove that pipeline first")
        layouts = file.layouts
    roles: dict[str, set[int]] = {}   # layout -> the set numbers the file binds it at
    for p in file.pipelines if existing is not None else ():
        for i, lay in enumerate(p.layouts):
            roles.setdefault(lay.name, set()).add(i)
    sets = _merge_sets(stages)
    chosen: list[str] = []
    text = []
    for n in range(max(sets) + 1 if sets else 0):
        need = sets.get(n, {})
        pushed = any(layouts[c].push_descriptor for c in chosen if c in layouts)
        # a layout keeps its role: the set number the file's pipelines bind it at (any, while none does)
        fit = [lay for lay in layouts.values() if _fits(lay, need) and not (pushed and lay.push_descriptor)
               and (need or not lay.bindings) and n in roles.get(lay.name, {n})]
        if fit:
            # the closest fit: fewest bindings beyond those needed
            chosen.append(min(fit, key=lambda lay: (len(lay.bindings), lay.name)).name)
            continue
        lname = f"{name}_set{n}"
        k = 2
        while lname in layouts or lname in chosen:
            lname = f"{name}_set{n}_{k}"
            k += 1
        chosen.append(lname)
        text.append(_layout_text(lname, need) if need else f"[layouts.{lname}]   # set {n} is unused\nbindings = []\n")
    by_role: dict[str, list[Stage]] = {}
    for s in stages:
        by_role.setdefault(s.role, []).append(s)
    body = [f"[[{kind}]]", f"name = {_q(name)}"]
    if kind == "graphics":
        body += _graphics_stages(by_role, patch_points, geometry_input)
    elif kind == "compute":
        body.append(f"shader = {by_role['shader'][0].ref}")
    else:
        # a device without ray tracing then reports the pipeline skipped, not unsupported
        body.append('requires = ["ray_tracing_pipeline"]')
        body.append(f"raygen = {by_role['raygen'][0].ref}")
        if "miss" in by_role:
            body.append("miss = [" + ", ".join(s.ref for s in by_role["miss"]) + "]")
        group = [f"{role} = {by_role[role][0].ref}" for role in ("closest_hit", "any_hit", "intersection")
                 if role in by_role]
        if group:
            body.append("hit_groups = [{ " + ", ".join(group) + " }]")
        if "callable" in by_role:
            body.append("callable = [" + ", ".join(s.ref for s in by_role["callable"]) + "]")
        depth, chain = recursion
        body.append(f"max_recursion_depth = {depth}   # {chain or 'no shader calls'}")
    body.append(f"layouts = {_list(chosen)}")
    ranges = _push_ranges(stages)
    if ranges:
        body.append("push_constants = [" + ", ".join(
            f"{{ stages = {_list(st)}, offset = {off}, size = {size} }}" for st, off, size in ranges) + "]")
    if kind == "graphics" and "vertex" in by_role:
        lines, stride = _vertex_attributes(by_role["vertex"][0])
        if lines:
            body.append(f"vertex_bindings = [{{ binding = 0, stride = {stride} }}]")
            body.append("vertex_attributes = [\n" + "\n".join(lines) + "\n]")
    if kind == "graphics":
        if "fragment" in by_role:
            formats = _color_formats(by_role["fragment"][0])
            if formats:
                body.append("color_formats = [\n" + "\n".join(f"  {_q(f)},   # {note}" for f, note in formats)
                            + "\n]")
    return "\n".join(text + ["\n".join(body) + "\n"])


def _graphics_stages(by_role: dict[str, list[Stage]], patch_points: int, geometry_input: str | None) -> list[str]:
    """A graphics pipeline's stage lines, with the topology a geometry
    shader's input asks for and the tessellation patch size."""
    body = [f"{role} = {by_role[role][0].ref}" for role in ROLES["graphics"] if role in by_role]
    if geometry_input is not None and geometry_input != "triangles" and "tess_control" not in by_role:
        first, *others = GEOMETRY_TOPOLOGIES[geometry_input]
        body.append(f"topology = {_q(first)}   # guess: {by_role['geometry'][0].path} takes "
                    f"{geometry_input.replace('_', ' ')}" + "".join(f"; or {_q(o)}" for o in others))
    if "tess_control" in by_role:
        body.append(f"patch_control_points = {patch_points or 3}   # guess: from "
                    f"{by_role['tess_control'][0].path}'s output vertices ({patch_points or 'none'})")
    return body


# the keys of each kind, in the order the TOML writes them, and their stages
ROLES = {"graphics": {"task": "task", "mesh": "mesh", "vertex": "vert", "tess_control": "tesc",
                      "tess_evaluation": "tese", "geometry": "geom", "fragment": "frag"}, "compute": {"shader": "comp"},
         "ray_tracing": {"raygen": "rgen", "miss": "rmiss", "closest_hit": "rchit", "any_hit": "rahit",
                         "intersection": "rint", "callable": "rcall"}}


def init_pipeline(kind: str, name: str, shaders: list[tuple[str, Path]], options: Any, cache_dir: Path,
                  engine: str, base: Path, existing: Path | None = None,
                  defines: tuple[tuple[str, str | None], ...] = ()) -> str:
    """Reflect ``shaders`` ((role, path) pairs, each built with ``defines``)
    through the build cache, as ``pipelines`` compiles them for a file in
    ``base``, and return the TOML of their pipeline."""
    import os

    from ..builder.plan import ShaderJob
    from ..builder.runner import displayed
    from ..cache.compiler import CachedShaderCompiler
    from ..compile import ShaderCompiler
    from ..reflection import ShaderReflector, _Failed
    from ..stages import ShaderStage, stage_of
    from ..variant import ordered
    from .model import ShaderRef

    cached = CachedShaderCompiler(ShaderCompiler(options, engine=engine), cache_dir, options.project_dir, memory=False)
    refl = ShaderReflector(cached, cache_dir)
    defines = ordered(defines)
    if defines:
        options = dataclasses.replace(options, defines=options.defines + defines)
    stages = []
    refs: dict[str, list[tuple[Any, Any]]] = {}
    given = []
    for role, path in shaders:
        refs.setdefault(role, [])
        flag = f"--{role.replace('_', '-')} {path}"
        source = path.resolve()
        if not source.is_file():
            raise UsageError(f"{flag}: no such file")
        if base not in source.parents:
            raise UsageError(f"{flag} is outside {base}, the folder of the pipelines file",
                             hint="shader paths in a pipelines file stay inside its folder: choose --output-file "
                                  "or --root above the shaders")
        stage = ShaderStage(ROLES[kind][role])
        if stage_of(source) is not stage:   # x.mesh or x.mesh.glsl, as build names stages
            raise UsageError(f"{flag}: expected a .{stage.value} file for {flag.split()[0]} "
                             f"(x.{stage.value} or x.{stage.value}.glsl)")
        rel = Path(os.path.relpath(source, base)).as_posix()
        given.append((role, path, ShaderJob(source, base, rel, stage, defines)))
    refl.compile_all([(job, options) for _, _, job in given], os.cpu_count() or 1)
    for role, path, job in given:
        try:
            doc = refl.variant(job, options, "")
        except _Failed as e:
            text = "\n".join(displayed(d).format() for d in e.diagnostics) or f"{path}: failed"
            raise CompileError(f"{path} does not compile:\n{text}") from None
        if job.stage.is_ray_tracing or job.stage in (ShaderStage.TESS_CONTROL, ShaderStage.GEOMETRY):
            built = refl.compile(job, options)     # compile_all's: a crash was reported above
            refs[role].append((ShaderRef(job.source, job.rel, job.stage, defines), refl.used(built.spirv, options)))
        stages.append(Stage(role, job.rel, doc, defines))
    recursion = _recursion(name, refs) if kind == "ray_tracing" else (1, "")
    points = dict(refs["tess_control"][0][1].limits).get("output_vertices", 0) if refs.get("tess_control") else 0
    prim = geometry_input(refs["geometry"][0][1]) if refs.get("geometry") else None
    return pipeline_toml(kind, name, stages, existing, recursion, points, prim)


def _recursion(name: str, refs: dict[str, list[tuple[Any, Any]]]) -> tuple[int, str]:
    """The recursion depth of a ray tracing pipeline made of ``refs`` (role
    -> (ShaderRef, Reflection)), and the chain of calls that needs it."""
    from .interface import CALL_NAMES, ray_recursion
    from .model import HitGroup, RTPipelineDesc

    one = {role: [r for r, _ in pairs] for role, pairs in refs.items()}
    group = HitGroup(*(one[role][0] if one.get(role) else None for role in ("closest_hit", "any_hit", "intersection")))
    p = RTPipelineDesc(name, "ray_tracing", (), (), None, one["raygen"][0], tuple(one.get("miss", ())),
                       (group,) if group.shaders() else (), tuple(one.get("callable", ())), 1)
    depth, chain = ray_recursion(p, {r.variant: refl for pairs in refs.values() for r, refl in pairs})
    return depth, " -> ".join(f"{s.rel} ({CALL_NAMES[call]})" for s, call in chain)


def append_to(path: Path, text: str) -> None:
    """Append ``text`` to the pipelines file ``path`` (created if absent),
    only when the result still parses; the file is replaced whole."""
    import os

    from ..cache.files import atomic_write

    old = path.read_text() if path.exists() else ""
    new = (old.rstrip("\n") + "\n\n" + text) if old.strip() else text
    tmp = path.with_name(f".{path.name}.init-{os.getpid()}")
    try:
        tmp.write_text(new)
        try:
            load_pipeline_file(tmp)
        except ConfigError as e:   # a bug of init: say so, and leave the file as it was
            raise ConfigError(f"{path} left unchanged: the pipeline written for it does not parse ({e.message})",
                              hint="please report this, with the shaders") from None
    finally:
        try:
            tmp.unlink()
        except OSError:
            pass
    atomic_write(path, new.encode())
