"""What a SPIR-V module statically uses, read from its instructions: which
push-constant members it accesses, and the shader calls (OpTraceRayKHR,
OpExecuteCallableKHR) it makes; and for ``reflect``, its workgroup size
behind spec constants and its ray tracing interfaces. spirv-cross reports
none of these (or, for the workgroup size, only the spec ids).

Only the instructions that matter here are decoded (SPIR-V spec, section 3).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Iterator

OP_NAME, OP_MEMBER_NAME = 5, 6
OP_CONSTANT = 43
OP_FUNCTION_CALL = 57
OP_VARIABLE, OP_LOAD, OP_COPY_MEMORY, OP_COPY_MEMORY_SIZED = 59, 61, 63, 64
OP_ACCESS_CHAINS = (65, 66, 67, 70)   # OpAccessChain, OpInBounds.., OpPtrAccessChain, OpInBoundsPtr..
OP_PTR_ACCESS_CHAINS = (67, 70)
OP_COPY_OBJECT = 83
OP_TRACE_RAY_KHR, OP_EXECUTE_CALLABLE_KHR = 4445, 4446
STORAGE_PUSH_CONSTANT = 9
RAY_FLAG_SKIP_CLOSEST_HIT = 0x8


@dataclasses.dataclass(frozen=True)
class ShaderCall:
    """One OpTraceRayKHR or OpExecuteCallableKHR; a field is None when its
    operand is not a constant (any shader of that kind may be reached)."""
    kind: str                 # "trace" | "callable"
    ray_flags: int | None = None
    miss_index: int | None = None
    callable_index: int | None = None

    @property
    def skips_closest_hit(self) -> bool:
        return self.ray_flags is not None and bool(self.ray_flags & RAY_FLAG_SKIP_CLOSEST_HIT)


def instructions(spirv: bytes) -> Iterator[tuple[int, memoryview]]:
    """(opcode, operand words) for every instruction after the header."""
    words = memoryview(spirv).cast("I")
    i, n = 5, len(words)
    while i < n:
        op, count = words[i] & 0xFFFF, words[i] >> 16
        if count == 0 or i + count > n:
            return
        yield op, words[i + 1:i + count]
        i += count


@dataclasses.dataclass(frozen=True)
class StaticUse:
    push_members: tuple[int, ...] | None   # member indices read; None: no push constants used
    push_whole: bool                        # the block is used as a whole (loaded, copied, passed)
    calls: tuple[ShaderCall, ...]


def static_use(spirv: bytes) -> StaticUse:
    """Push-constant members and shader calls that ``spirv`` uses."""
    constants: dict[int, int] = {}
    push_vars: set[int] = set()
    members: set[int] = set()
    whole = False
    used = False
    calls: list[ShaderCall] = []
    for op, w in instructions(spirv):
        if op == OP_CONSTANT and len(w) >= 3:
            constants[w[1]] = w[2]
        elif op == OP_VARIABLE and len(w) >= 3 and w[2] == STORAGE_PUSH_CONSTANT:
            push_vars.add(w[1])
        elif op in OP_ACCESS_CHAINS and len(w) >= 3 and w[2] in push_vars:
            used = True
            first = 4 if op in OP_PTR_ACCESS_CHAINS else 3   # OpPtrAccessChain has an Element operand
            if len(w) > first and w[first] in constants:
                members.add(constants[w[first]])
            else:
                whole = True
        elif op in (OP_LOAD, OP_COPY_OBJECT) and len(w) >= 3 and w[2] in push_vars:
            used = whole = True
        elif op in (OP_COPY_MEMORY, OP_COPY_MEMORY_SIZED) and len(w) >= 2 and w[1] in push_vars:
            used = whole = True
        elif op == OP_FUNCTION_CALL and any(x in push_vars for x in w[3:]):
            used = whole = True
        elif op == OP_TRACE_RAY_KHR and len(w) >= 6:
            calls.append(ShaderCall("trace", constants.get(w[1]), miss_index=constants.get(w[5])))
        elif op == OP_EXECUTE_CALLABLE_KHR and len(w) >= 1:
            calls.append(ShaderCall("callable", callable_index=constants.get(w[0])))
    return StaticUse(tuple(sorted(members)) if used else None, whole, tuple(calls))


def workgroup_size(spirv: bytes) -> dict[str, list[int | None]] | None:
    """The workgroup size behind a ``WorkgroupSize`` built-in composite, a
    ``LocalSizeId`` or a ``LocalSize`` execution mode: ``{"size",
    "spec_ids"}``, each dimension a literal size or the id of the spec
    constant that sets it. None for a module with none of them."""
    spec_id: dict[int, int] = {}
    builtin_wg: int | None = None
    values: dict[int, int] = {}
    composites: dict[int, list[int]] = {}
    local_size_id: list[int] | None = None
    local_size: list[int] | None = None
    for op, w in instructions(spirv):
        if op == 71 and len(w) >= 3:            # OpDecorate target decoration literal
            if w[1] == 1:                       # SpecId
                spec_id[w[0]] = w[2]
            elif w[1] == 11 and w[2] == 25:     # BuiltIn WorkgroupSize
                builtin_wg = w[0]
        elif op in (43, 50) and len(w) >= 3:    # OpConstant, OpSpecConstant: type id value
            values[w[1]] = w[2]
        elif op in (44, 51):                    # OpConstantComposite, OpSpecConstantComposite: type id parts
            composites[w[1]] = list(w[2:])
        elif op == 331 and len(w) == 5 and w[1] == 38:   # OpExecutionModeId entry LocalSizeId x y z
            local_size_id = list(w[2:5])
        elif op == 16 and len(w) == 5 and w[1] == 17:    # OpExecutionMode entry LocalSize x y z (literals)
            local_size = list(w[2:5])
    if builtin_wg is None and local_size_id is None and local_size is not None:
        return {"size": local_size, "spec_ids": [None, None, None]}
    parts = composites.get(builtin_wg) if builtin_wg is not None else local_size_id
    if not parts or len(parts) != 3:
        return None
    return {"size": [None if p in spec_id else values.get(p) for p in parts],
            "spec_ids": [spec_id.get(p) for p in parts]}


# storage classes of the ray tracing interfaces (SPIR-V spec, section 3.7)
RAY_STORAGE = {5328: "callable_data", 5329: "incoming_callable_data", 5338: "ray_payload",
               5339: "hit_attribute", 5342: "incoming_ray_payload"}


def ray_interfaces(spirv: bytes) -> list[dict[str, Any]]:
    """The ray payloads, callable data and hit attributes a module declares:
    ``{"kind", "size"}``, the size in bytes with members packed without
    padding (these interfaces carry no explicit layout, and GLSL's payload
    locations do not reach SPIR-V)."""
    out = [{"kind": RAY_STORAGE[sc], "size": size} for sc, size in declared_sizes(spirv, set(RAY_STORAGE))]
    return sorted(out, key=lambda d: (d["kind"], d["size"]))


STORAGE_TASK_PAYLOAD = 5402   # TaskPayloadWorkgroupEXT: taskPayloadSharedEXT


def declared_sizes(spirv: bytes, storages: set[int]) -> list[tuple[int, int]]:
    """(storage class, size in bytes) of each variable in ``storages``, its
    members packed without padding."""
    scalars: dict[int, int] = {}                 # type id -> bytes
    composite: dict[int, tuple[str, list[int]]] = {}
    constants: dict[int, int] = {}
    pointers: dict[int, int] = {}                # pointer type id -> pointee
    found: list[tuple[int, int]] = []            # (storage class, pointer type) of each variable
    for op, w in instructions(spirv):
        if op in (21, 22):                       # OpTypeInt / OpTypeFloat: width in bits
            scalars[w[0]] = w[1] // 8
        elif op == 20:                           # OpTypeBool
            scalars[w[0]] = 4
        elif op in (23, 24):                     # OpTypeVector / OpTypeMatrix: of n
            composite[w[0]] = ("repeat", [w[1], w[2]])
        elif op == 28:                           # OpTypeArray elem length-constant
            composite[w[0]] = ("array", [w[1], w[2]])
        elif op == 30:                           # OpTypeStruct members
            composite[w[0]] = ("struct", list(w[1:]))
        elif op == 32:                           # OpTypePointer storage type
            pointers[w[0]] = w[2]
        elif op == OP_CONSTANT and len(w) >= 3:  # type id value
            constants[w[1]] = w[2]
        elif op == OP_VARIABLE and len(w) >= 3 and w[2] in storages:   # type id storage
            found.append((w[2], w[0]))

    def size(t: int, depth: int = 0) -> int:
        if t in scalars:
            return scalars[t]
        kind, parts = composite.get(t, ("", []))
        if depth > 32 or not parts:
            return 0
        if kind == "repeat":
            return size(parts[0], depth + 1) * parts[1]
        if kind == "array":
            return size(parts[0], depth + 1) * constants.get(parts[1], 0)
        return sum(size(m, depth + 1) for m in parts)

    return [(sc, size(pointers.get(ptr, 0))) for sc, ptr in found]


# execution modes with the literals a device limits (SPIR-V spec, section 3.6)
EXECUTION_LIMITS = {0: "invocations", 26: "output_vertices", 5270: "output_primitives"}
# geometry input primitives (execution modes without operands)
INPUT_PRIMITIVES = {19: "points", 20: "lines", 21: "lines_adjacency", 22: "triangles", 23: "triangles_adjacency"}
# what the tessellator generates: Triangles and Quads give triangles, Isolines lines (PointMode: points)
TESS_MODES = {22: "triangles", 24: "triangles", 25: "lines"}
POINT_MODE = 10


def stage_limits(spirv: bytes) -> dict[str, int]:
    """What a module's execution modes ask of the device's limits: geometry
    ``invocations``, ``output_vertices`` (geometry, tessellation control,
    mesh), ``output_primitives`` (mesh), the literal ``local_size_x/y/z``,
    the ``task_payload`` size in bytes of a task or mesh shader, and the
    ``input_primitive`` (an INPUT_PRIMITIVES mode) of a geometry shader, and
    ``point_mode`` and ``tess_mode`` (a TESS_MODES mode) of a tessellation
    shader."""
    out: dict[str, int] = {}
    constants: dict[int, int] = {}
    size_ids: list[int] = []
    for op, w in instructions(spirv):
        if op == 16 and len(w) >= 3:             # OpExecutionMode entry mode literals
            if w[1] in EXECUTION_LIMITS:
                out[EXECUTION_LIMITS[w[1]]] = w[2]
            elif w[1] == 17 and len(w) == 5:     # LocalSize x y z
                out.update(zip(("local_size_x", "local_size_y", "local_size_z"), w[2:5]))
        elif op == 16 and len(w) == 2:          # modes without operands (Triangles is both kinds)
            if w[1] in INPUT_PRIMITIVES:
                out["input_primitive"] = w[1]
            if w[1] in TESS_MODES:
                out["tess_mode"] = w[1]
            if w[1] == POINT_MODE:
                out["point_mode"] = 1
        elif op == 331 and len(w) == 5 and w[1] == 38:   # OpExecutionModeId entry LocalSizeId x y z
            size_ids = list(w[2:5])     # glslang's form for mesh and task shaders at SPIR-V 1.6
        elif op == OP_CONSTANT and len(w) >= 3:
            constants[w[1]] = w[2]
    if size_ids and all(i in constants for i in size_ids):   # a spec constant size is left unchecked
        out.update(zip(("local_size_x", "local_size_y", "local_size_z"), (constants[i] for i in size_ids)))
    payload = declared_sizes(spirv, {STORAGE_TASK_PAYLOAD})
    if payload:
        out["task_payload"] = payload[0][1]
    return out
