"""The raw cffi layer of the PyPI ``vulkan`` package, and the helpers every
create call uses.

Only ``vulkan.ffi`` and ``vulkan.lib`` are used: the package's module-level
constants and struct helpers carry wrong sTypes and free embedded strings
early (see ../shared/notes/vulkan-python.md). Every struct is ``ffi.new``-ed
through these helpers and held in a per-call ``keep`` list until the create
call returns.
"""
from __future__ import annotations

import struct
import time
from typing import Any

import vulkan as _vk

from .. import enums

ffi: Any = _vk.ffi
lib: Any = _vk.lib


class VulkanError(Exception):
    def __init__(self, call: str, result: int) -> None:
        super().__init__(f"{call} returned {result_name(result)}")
        self.result = result


def result_name(code: int) -> str:
    for name in dir(lib):
        if name.startswith("VK_") and not name.startswith("VK_STRUCTURE") and getattr(lib, name) == code:
            if name.startswith(("VK_SUCCESS", "VK_NOT_READY", "VK_TIMEOUT", "VK_INCOMPLETE", "VK_ERROR",
                                "VK_PIPELINE_COMPILE", "VK_OPERATION", "VK_THREAD")):
                return name
    return f"VkResult {code}"


def check(call: str, result: int) -> None:
    if result != 0:
        raise VulkanError(call, result)


def cstr(keep: list[Any], s: str) -> Any:
    c = ffi.new("char[]", s.encode())
    keep.append(c)
    return c


def new(keep: list[Any], ctype: str, stype: str | None = None, **fields: Any) -> Any:
    p = ffi.new(ctype + "*")
    if stype:
        p.sType = getattr(lib, stype)
    for k, v in fields.items():
        setattr(p, k, v)
    keep.append(p)
    return p


def array(keep: list[Any], ctype: str, items: list[Any]) -> Any:
    if not items:
        return ffi.NULL
    a = ffi.new(f"{ctype}[]", items)
    keep.append(a)
    return a


def version(v: int) -> str:
    return f"{v >> 22}.{(v >> 12) & 0x3FF}.{v & 0xFFF}"


def timed_create(name: str, fn: Any, *args: Any) -> tuple[Any, float]:
    """Call a vkCreate*Pipelines entry point for one pipeline (``args`` up
    to its create info); returns (pipeline, seconds inside the driver)."""
    out = ffi.new("VkPipeline*")
    t = time.perf_counter()
    r = fn(*args, ffi.NULL, out)
    seconds = time.perf_counter() - t
    check(name, r)
    return out[0], seconds


def shader_stage(keep: list[Any], s: Any, stage: str, module: Any, spec: Any = ffi.NULL) -> None:
    """Fill the VkPipelineShaderStageCreateInfo ``s``: entry point main."""
    s.sType = lib.VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO
    s.stage = enums.stage_bits((stage,))
    s.module = module
    s.pName = cstr(keep, "main")
    s.pSpecializationInfo = spec


def specialization_info(keep: list[Any], constants: tuple[tuple[int, Any], ...], types: dict[int, str]) -> Any:
    """A VkSpecializationInfo for ``constants`` packed as the shader declares
    them (``types``: constant id -> its type); NULL when there are none."""
    if not constants:
        return ffi.NULL
    entries = ffi.new("VkSpecializationMapEntry[]", len(constants))
    data = b""
    for i, (cid, v) in enumerate(constants):
        packed = _pack_spec(v, types.get(cid, ""))
        entries[i].constantID, entries[i].offset, entries[i].size = cid, len(data), len(packed)
        data += packed
    buf = ffi.new("char[]", data)
    keep += [entries, buf]
    return new(keep, "VkSpecializationInfo", None, mapEntryCount=len(constants), pMapEntries=entries,
               dataSize=len(data), pData=buf)


def _pack_spec(v: int | float | bool, shader_type: str) -> bytes:
    wide = shader_type in ("int64_t", "uint64_t", "double")
    if isinstance(v, bool):
        return struct.pack("<I", int(v))
    if isinstance(v, float) or shader_type in ("float", "double"):
        return struct.pack("<d" if wide else "<f", float(v))
    if wide:
        return struct.pack("<q" if v < 0 else "<Q", v)
    return struct.pack("<i" if v < 0 else "<I", v)
