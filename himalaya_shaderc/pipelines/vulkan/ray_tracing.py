"""create_rt_pipeline: one ray tracing pipeline, and its shader binding
table written to a device buffer to prove the layout is legal there."""
from __future__ import annotations

from typing import Any, Callable

from ..model import RTPipelineDesc
from ..sbt import SBTError, SBTLimits, fill_sbt, layout_sbt
from .api import check, ffi, lib, new, shader_stage, timed_create
from .device import Device

SHADER_UNUSED = 0xFFFFFFFF


def create_rt_pipeline(dev: Device, p: RTPipelineDesc, layout: Any, module: Callable[[str], Any],
                       keep: list[Any]) -> tuple[Any, float, dict[str, Any]]:
    """Create ``p`` with ``layout``, then its SBT. Returns (pipeline,
    seconds inside the driver, {"sbt": regions and limits})."""
    order: list[tuple[str, str]] = [("raygen", p.raygen.variant)] + [("miss", m.variant) for m in p.miss]
    for g in p.hit_groups:
        for stage, ref in (("closest_hit", g.closest_hit), ("any_hit", g.any_hit),
                           ("intersection", g.intersection)):
            if ref is not None:
                order.append((stage, ref.variant))
    order += [("callable", c.variant) for c in p.callable]
    stages = ffi.new("VkPipelineShaderStageCreateInfo[]", len(order))
    keep.append(stages)
    for i, (stage, variant) in enumerate(order):
        shader_stage(keep, stages[i], stage, module(variant))
    n_groups = 1 + len(p.miss) + len(p.hit_groups) + len(p.callable)
    groups = ffi.new("VkRayTracingShaderGroupCreateInfoKHR[]", n_groups)
    keep.append(groups)
    for i in range(n_groups):
        g = groups[i]
        g.sType = lib.VK_STRUCTURE_TYPE_RAY_TRACING_SHADER_GROUP_CREATE_INFO_KHR
        g.generalShader = g.closestHitShader = g.anyHitShader = g.intersectionShader = SHADER_UNUSED
    # groups in SBT order: raygen, misses, hit groups, callables; stages in the same order
    general = lib.VK_RAY_TRACING_SHADER_GROUP_TYPE_GENERAL_KHR
    kinds = [None] * (1 + len(p.miss)) + list(p.hit_groups) + [None] * len(p.callable)
    si = 0
    for gi, hg in enumerate(kinds):
        if hg is None:
            groups[gi].type = general
            groups[gi].generalShader = si
            si += 1
            continue
        groups[gi].type = (lib.VK_RAY_TRACING_SHADER_GROUP_TYPE_PROCEDURAL_HIT_GROUP_KHR if hg.intersection
                           else lib.VK_RAY_TRACING_SHADER_GROUP_TYPE_TRIANGLES_HIT_GROUP_KHR)
        for field, ref in (("closestHitShader", hg.closest_hit), ("anyHitShader", hg.any_hit),
                           ("intersectionShader", hg.intersection)):
            if ref is not None:
                setattr(groups[gi], field, si)
                si += 1
    info = new(keep, "VkRayTracingPipelineCreateInfoKHR", "VK_STRUCTURE_TYPE_RAY_TRACING_PIPELINE_CREATE_INFO_KHR",
               stageCount=len(order), pStages=stages, groupCount=n_groups, pGroups=groups,
               maxPipelineRayRecursionDepth=p.max_recursion_depth, layout=layout)
    pipeline, seconds = timed_create("vkCreateRayTracingPipelinesKHR", dev.proc("vkCreateRayTracingPipelinesKHR"),
                                     dev.device, ffi.NULL, ffi.NULL, 1, info)
    try:
        sbt = _write_sbt(dev, pipeline, p, n_groups)
    except BaseException:
        lib.vkDestroyPipeline(dev.device, pipeline, ffi.NULL)
        raise
    return pipeline, seconds, {"sbt": sbt}


def _write_sbt(dev: Device, pipeline: Any, p: RTPipelineDesc, n_groups: int) -> dict[str, Any]:
    """Lay out and fill the SBT of ``pipeline`` in a host-visible buffer at
    a device address; returns its regions with their addresses."""
    lim = dev.info["sbt"]
    limits = SBTLimits(lim["handle_size"], lim["handle_alignment"], lim["base_alignment"], lim["max_stride"])
    layout = layout_sbt(limits, 1, len(p.miss), len(p.hit_groups), len(p.callable))
    size = limits.handle_size * n_groups
    handles = ffi.new("char[]", size)
    get = dev.proc("vkGetRayTracingShaderGroupHandlesKHR")
    check("vkGetRayTracingShaderGroupHandlesKHR", get(dev.device, pipeline, 0, n_groups, size, handles))
    table = fill_sbt(layout, bytes(ffi.buffer(handles, size)), limits.handle_size)
    keep: list[Any] = []
    alloc = layout.total_size + limits.base_alignment   # room to align the start address
    binfo = new(keep, "VkBufferCreateInfo", "VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO", size=alloc,
                usage=lib.VK_BUFFER_USAGE_SHADER_BINDING_TABLE_BIT_KHR
                | lib.VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT)
    buf = ffi.new("VkBuffer*")
    check("vkCreateBuffer", lib.vkCreateBuffer(dev.device, binfo, ffi.NULL, buf))
    mem = ffi.new("VkDeviceMemory*")
    try:
        req = ffi.new("VkMemoryRequirements*")
        lib.vkGetBufferMemoryRequirements(dev.device, buf[0], req)
        mprops = ffi.new("VkPhysicalDeviceMemoryProperties*")
        lib.vkGetPhysicalDeviceMemoryProperties(dev.physical, mprops)
        want = lib.VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT | lib.VK_MEMORY_PROPERTY_HOST_COHERENT_BIT
        mtype = next(i for i in range(mprops.memoryTypeCount) if req.memoryTypeBits & (1 << i)
                     and mprops.memoryTypes[i].propertyFlags & want == want)
        flags = new(keep, "VkMemoryAllocateFlagsInfo", "VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_FLAGS_INFO",
                    flags=lib.VK_MEMORY_ALLOCATE_DEVICE_ADDRESS_BIT)
        ainfo = new(keep, "VkMemoryAllocateInfo", "VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_INFO", pNext=flags,
                    allocationSize=req.size, memoryTypeIndex=mtype)
        check("vkAllocateMemory", lib.vkAllocateMemory(dev.device, ainfo, ffi.NULL, mem))
        check("vkBindBufferMemory", lib.vkBindBufferMemory(dev.device, buf[0], mem[0], 0))
        dinfo = new(keep, "VkBufferDeviceAddressInfo", "VK_STRUCTURE_TYPE_BUFFER_DEVICE_ADDRESS_INFO",
                    buffer=buf[0])
        address = lib.vkGetBufferDeviceAddress(dev.device, dinfo)
        pad = (-address) % limits.base_alignment
        ptr = ffi.new("void**")
        check("vkMapMemory", lib.vkMapMemory(dev.device, mem[0], 0, alloc, 0, ptr))
        ffi.memmove(ffi.cast("char*", ptr[0]) + pad, table, len(table))
        lib.vkUnmapMemory(dev.device, mem[0])
        start = address + pad
        regions = layout.to_json()
        for r in layout.regions:
            if r.count and (start + r.offset) % limits.base_alignment:
                raise SBTError(f"{r.name} region address is not aligned to {limits.base_alignment}")
            regions[r.name]["address"] = hex(start + r.offset) if r.count else "0x0"
        return {"limits": lim, "regions": regions, "bytes": layout.total_size}
    finally:
        lib.vkDestroyBuffer(dev.device, buf[0], ffi.NULL)
        if mem[0] != ffi.NULL:
            lib.vkFreeMemory(dev.device, mem[0], ffi.NULL)
