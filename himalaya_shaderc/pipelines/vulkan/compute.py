"""create_compute_pipeline: one compute pipeline, with its specialization
constants packed as the shader declares them."""
from __future__ import annotations

import struct
from typing import Any, Callable

from ..model import ComputePipelineDesc
from .api import ffi, lib, new, shader_stage, timed_create
from .device import Device


def create_compute_pipeline(dev: Device, p: ComputePipelineDesc, layout: Any, module: Callable[[str], Any],
                            keep: list[Any], spec_types: dict[int, str]) -> tuple[Any, float]:
    """Create ``p`` with ``layout``; ``spec_types`` maps a constant id to its
    type in the shader. Returns (pipeline, seconds inside the driver)."""
    spec = ffi.NULL
    if p.specialization:
        entries = ffi.new("VkSpecializationMapEntry[]", len(p.specialization))
        data = b""
        for i, (cid, v) in enumerate(p.specialization):
            packed = _pack_spec(v, spec_types.get(cid, ""))
            entries[i].constantID, entries[i].offset, entries[i].size = cid, len(data), len(packed)
            data += packed
        buf = ffi.new("char[]", data)
        keep += [entries, buf]
        spec = new(keep, "VkSpecializationInfo", None, mapEntryCount=len(p.specialization), pMapEntries=entries,
                   dataSize=len(data), pData=buf)
    info = new(keep, "VkComputePipelineCreateInfo", "VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO", layout=layout)
    shader_stage(keep, info.stage, "compute", module(p.shader.variant), spec)
    return timed_create("vkCreateComputePipelines", lib.vkCreateComputePipelines, dev.device, ffi.NULL, 1,
                        info)


def _pack_spec(v: int | float | bool, shader_type: str) -> bytes:
    wide = shader_type in ("int64_t", "uint64_t", "double")
    if isinstance(v, bool):
        return struct.pack("<I", int(v))
    if isinstance(v, float) or shader_type in ("float", "double"):
        return struct.pack("<d" if wide else "<f", float(v))
    if wide:
        return struct.pack("<q" if v < 0 else "<Q", v)
    return struct.pack("<i" if v < 0 else "<I", v)
