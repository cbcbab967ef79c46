"""What a SPIR-V module statically uses, read from its instructions: which
push-constant members it accesses, and the shader calls (OpTraceRayKHR,
OpExecuteCallableKHR) it makes. spirv-cross reports neither.

Only the instructions that matter here are decoded (SPIR-V spec, section 3).
"""
from __future__ import annotations

import dataclasses
from typing import Iterator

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
