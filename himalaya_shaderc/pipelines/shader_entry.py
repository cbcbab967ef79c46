"""One shader variant's entry of the ``reflect`` document (docs/reflect.md):
its descriptors, push constants, interface variables, specialization
constants, workgroup size and device needs, from spirv-cross's JSON of
the binding-preserving module and the Reflector's reflection of the
built one. reflection.py runs it over a build; ``pipelines init`` reads
its vertex formats.
"""
from __future__ import annotations

import math
from typing import Any

from ..stages import ShaderStage
from . import enums
from .features import FEATURE_STRUCTS, module_needs
from .reflect import RESOURCE_TYPES, InterfaceVar, Reflection, _type_size, glsl_type, header_info
from .spirv import ray_interfaces, workgroup_size

# GLSL scalar type of an interface variable -> VkFormat component suffix and size
_COMPONENT = {"float": ("sfloat", 4), "int": ("sint", 4), "uint": ("uint", 4), "double": ("sfloat", 8)}
_CHANNELS = ("r", "g", "b", "a")


def vertex_format(glsl_type: str) -> tuple[str, int] | None:
    """(VkFormat name as in our TOML, size in bytes) of a vertex input of
    GLSL type ``glsl_type``; None for types without one (matrices, 64-bit
    integers, structs)."""
    base = {"": "float", "i": "int", "u": "uint", "d": "double"}
    if glsl_type in ("float", "int", "uint", "double"):
        kind, n = glsl_type, 1
    elif len(glsl_type) >= 4 and glsl_type[-4:-1] == "vec" and glsl_type[:-4] in base and glsl_type[-1] in "234":
        kind, n = base[glsl_type[:-4]], int(glsl_type[-1])
    else:
        return None
    suffix, size = _COMPONENT[kind]
    bits = size * 8
    return "".join(f"{c}{bits}" for c in _CHANNELS[:n]) + "_" + suffix, size * n


def format_class(glsl_type: str) -> str:
    """float | int | uint: the attachment format class a fragment output of
    GLSL type ``glsl_type`` needs."""
    base = InterfaceVar(0, glsl_type).base
    return base if base in ("int", "uint") else "float"


def descriptor_type(key: str, resource: dict[str, Any]) -> str:
    """The Vulkan descriptor type (our TOML's name) of one spirv-cross resource."""
    texel = str(resource.get("type", "")).endswith("Buffer")
    if key in ("textures", "separate_images") and texel:
        return "uniform_texel_buffer"
    if key == "images" and texel:
        return "storage_texel_buffer"
    return RESOURCE_TYPES[key][0]


def glsl_array(v: dict[str, Any]) -> list[int]:
    """A variable's or member's array sizes in GLSL order (``float w[2][3]``:
    [2, 3]; spirv-cross lists them innermost first), 0 for runtime-sized."""
    return [int(n) for n in reversed(v.get("array") or [])]


def shader_entry(cross: dict[str, Any], used: Reflection, built: bytes, stage_ext: str,
                 declared: bytes) -> dict[str, Any]:
    """One variant's reflection, without its source, defines and output:
    ``cross`` is spirv-cross's JSON of the binding-preserving module
    ``declared``, ``used`` the Reflector's reflection of the ``built`` one."""
    types = cross.get("types", {})
    entry = (cross.get("entryPoints") or [{}])[0]
    stage = enums.STAGE_OF_EXT[stage_ext]
    bindings = _bindings(cross, used, stage)
    inputs, outputs = _interfaces(cross, types, stage)
    caps, exts, features = _device_needs(built, used, bindings, stage_ext)
    doc: dict[str, Any] = {
        "entry_point": entry.get("name", "main"),
        "bindings": bindings, "push_constants": _push_constants(cross, used, types), "inputs": inputs,
        "outputs": outputs, "specialization": _specialization(cross), "workgroup": _workgroup(entry, stage, built),
        "ray_interfaces": ray_interfaces(declared) if ShaderStage(stage_ext).is_ray_tracing else [],
        "capabilities": sorted(caps), "extensions": sorted(exts),
        "features": features,
    }
    return doc


def _bindings(cross: dict[str, Any], used: Reflection, stage: str) -> list[dict[str, Any]]:
    """Every declared descriptor, by (set, binding), with whether the built module uses it."""
    used_keys = {(r.set, r.binding) for r in used.resources}
    bindings = []
    for key in RESOURCE_TYPES:
        for r in cross.get(key, []):
            arr = r.get("array") or []
            runtime = bool(arr) and arr[0] == 0
            sb = (int(r.get("set", 0)), int(r.get("binding", 0)))
            bindings.append({"set": sb[0], "binding": sb[1], "type": descriptor_type(key, r),
                             "count": 0 if runtime else (math.prod(arr) if arr else 1), "runtime_array": runtime,
                             "name": r.get("name", ""), "stages": [stage], "used": sb in used_keys})
    bindings.sort(key=lambda b: (b["set"], b["binding"]))
    return bindings


def _push_constants(cross: dict[str, Any], used: Reflection, types: dict[str, Any]) -> dict[str, Any] | None:
    """The push-constant block's members, and the byte ranges the built module reads."""
    push = None
    for pc in cross.get("push_constants", []):
        members = []
        for m in types.get(pc["type"], {}).get("members", []):
            members.append({"name": m.get("name", ""), "type": glsl_type(m["type"], types),
                            "array": glsl_array(m), "offset": m.get("offset", 0),
                            "size": _type_size(m["type"], m, types)})
        size = max((m["offset"] + m["size"] for m in members), default=0)
        ranges: list[list[int]] = []        # the bytes this stage reads: its used members, merged
        for u in sorted(used.push_constants, key=lambda u: u.offset):
            if ranges and u.offset <= ranges[-1][1]:
                ranges[-1][1] = max(ranges[-1][1], u.end)
            else:
                ranges.append([u.offset, u.end])
        push = {"name": pc.get("name", ""), "size": size, "members": members, "used_ranges": ranges}
    return push


def _interfaces(cross: dict[str, Any], types: dict[str, Any],
                stage: str) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """(inputs, outputs) by location; a vertex input gets its VkFormat, a
    fragment output its attachment format class."""
    def interface(v: dict[str, Any], out: bool) -> dict[str, Any]:
        d: dict[str, Any] = {"location": int(v["location"]), "name": v.get("name", ""),
                             "type": glsl_type(v["type"], types), "array": glsl_array(v)}
        if out and stage == "fragment":
            d["format_class"] = format_class(v["type"])
        elif not out and stage == "vertex":
            f = vertex_format(v["type"])
            d["format"] = f[0] if f else None
        return d

    inputs = sorted((interface(v, False) for v in cross.get("inputs", []) if "location" in v),
                    key=lambda v: v["location"])
    outputs = sorted((interface(v, True) for v in cross.get("outputs", []) if "location" in v),
                     key=lambda v: v["location"])
    return inputs, outputs


def _specialization(cross: dict[str, Any]) -> list[dict[str, Any]]:
    """The specialization constants by id."""
    specs_by_id: dict[int, dict[str, Any]] = {}
    for s in cross.get("specialization_constants", []):   # gl_WorkGroupSize's may come twice
        if int(s["id"]) not in specs_by_id or s.get("name"):
            specs_by_id[int(s["id"])] = {"id": int(s["id"]), "name": s.get("name", ""), "type": s.get("type", ""),
                                         "default": s.get("default_value")}
    return [specs_by_id[i] for i in sorted(specs_by_id)]


def _workgroup(entry: dict[str, Any], stage: str, built: bytes) -> dict[str, Any] | None:
    """The local size, literal or by specialization constant id."""
    workgroup = None
    if "workgroup_size" in entry:
        is_spec = entry.get("workgroup_size_is_spec_constant_id") or [False] * 3
        sizes = entry["workgroup_size"]
        workgroup = {"size": [None if s else n for n, s in zip(sizes, is_spec)],
                     "spec_ids": [n if s else None for n, s in zip(sizes, is_spec)]}
        if any(is_spec):
            # spirv-cross gives 0 for the literal sizes beside a spec constant
            workgroup = workgroup_size(built) or workgroup
    elif stage in ("mesh", "task"):
        workgroup = workgroup_size(built)    # spirv-cross reports none for them
    return workgroup


def _device_needs(built: bytes, used: Reflection, bindings: list[dict[str, Any]],
                  stage_ext: str) -> tuple[tuple[str, ...], tuple[str, ...], dict[str, list[str]]]:
    """(SPIR-V capabilities, SPIR-V extensions, the device features and
    extensions the module needs)."""
    caps, exts, modes = header_info(built)
    features, device_exts = module_needs(caps, modes)
    if used.scalar_layout:
        features.add("v12.scalarBlockLayout")
    if any(b["type"] == "acceleration_structure" for b in bindings):
        features.add("as.accelerationStructure")
    if ShaderStage(stage_ext).is_ray_tracing:
        features.add("rtp.rayTracingPipeline")
    for f in features:
        ext = FEATURE_STRUCTS.get(f.split(".", 1)[0], ("", "", None))[2]
        if ext:
            device_exts.add(ext)
    return caps, exts, {"features": sorted(features), "extensions": sorted(device_exts)}
