"""The Driver a pipeline worker holds: a Device (device.py) with the
descriptor set layouts it has made, and ``create``, which proves one
pipeline by creating and destroying it.

Vulkan goes through the raw cffi layer (api.py). This module runs inside
pipeline worker processes (see pool.py); importing it imports every
module a worker needs, before the workers fork.
"""
from __future__ import annotations

from typing import Any

from .. import enums
from ..model import BindingDesc, ComputePipelineDesc, GraphicsPipelineDesc, PipelineDesc, RTPipelineDesc, SetLayoutDesc
from .api import array, check, ffi, lib, new
from .compute import create_compute_pipeline
from .device import Device
from .graphics import create_graphics_pipeline
from .ray_tracing import create_rt_pipeline


class Driver(Device):
    """A Device that creates pipelines; set layouts are made once per
    distinct description and kept until ``close``."""

    def __init__(self, device: str, validation: bool = True) -> None:
        super().__init__(device, validation)
        self._set_layouts: dict[SetLayoutDesc, Any] = {}

    def set_layout(self, desc: SetLayoutDesc) -> Any:
        hit = self._set_layouts.get(desc)
        if hit is not None:
            return hit
        keep: list[Any] = []
        bindings = ffi.new("VkDescriptorSetLayoutBinding[]", max(1, len(desc.bindings)))
        flags = ffi.new("VkDescriptorBindingFlags[]", max(1, len(desc.bindings)))
        keep += [bindings, flags]
        for i, b in enumerate(desc.bindings):
            bindings[i].binding = b.binding
            bindings[i].descriptorType = enums.const(enums.DESCRIPTOR_TYPES[b.type])
            bindings[i].descriptorCount = b.count
            bindings[i].stageFlags = enums.stage_bits(b.stages)
            flags[i] = _binding_flags(b)
        flag_info = new(keep, "VkDescriptorSetLayoutBindingFlagsCreateInfo",
                        "VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_BINDING_FLAGS_CREATE_INFO",
                        bindingCount=len(desc.bindings), pBindingFlags=flags)
        create_flags = 0
        if desc.push_descriptor:
            create_flags |= lib.VK_DESCRIPTOR_SET_LAYOUT_CREATE_PUSH_DESCRIPTOR_BIT_KHR
        if desc.update_after_bind:
            create_flags |= lib.VK_DESCRIPTOR_SET_LAYOUT_CREATE_UPDATE_AFTER_BIND_POOL_BIT
        info = new(keep, "VkDescriptorSetLayoutCreateInfo", "VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_CREATE_INFO",
                   pNext=flag_info, flags=create_flags, bindingCount=len(desc.bindings), pBindings=bindings)
        out = ffi.new("VkDescriptorSetLayout*")
        check("vkCreateDescriptorSetLayout", lib.vkCreateDescriptorSetLayout(self.device, info, ffi.NULL, out))
        self._set_layouts[desc] = out[0]
        return out[0]

    def pipeline_layout(self, p: PipelineDesc, keep: list[Any]) -> Any:
        sets = [self.set_layout(s) for s in p.layouts]
        ranges = ffi.new("VkPushConstantRange[]", max(1, len(p.push_constants)))
        keep.append(ranges)
        for i, r in enumerate(p.push_constants):
            ranges[i].stageFlags = enums.stage_bits(r.stages)
            ranges[i].offset = r.offset
            ranges[i].size = r.size
        info = new(keep, "VkPipelineLayoutCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO",
                   setLayoutCount=len(sets), pSetLayouts=array(keep, "VkDescriptorSetLayout", sets),
                   pushConstantRangeCount=len(p.push_constants), pPushConstantRanges=ranges)
        out = ffi.new("VkPipelineLayout*")
        check("vkCreatePipelineLayout", lib.vkCreatePipelineLayout(self.device, info, ffi.NULL, out))
        return out[0]

    def shader_module(self, spirv: bytes, keep: list[Any]) -> Any:
        code = ffi.from_buffer("uint32_t[]", spirv)
        keep.append(code)
        info = new(keep, "VkShaderModuleCreateInfo", "VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO",
                   codeSize=len(spirv), pCode=code)
        out = ffi.new("VkShaderModule*")
        check("vkCreateShaderModule", lib.vkCreateShaderModule(self.device, info, ffi.NULL, out))
        return out[0]

    # ---------------------------------------------------------- pipelines
    def create(self, p: PipelineDesc, spirv: dict[str, bytes],
               spec_types: dict[str, dict[int, str]]) -> dict[str, Any]:
        """Create (then destroy) pipeline ``p``. Returns {"seconds": driver
        time, "messages": layer messages during creation, "sbt": ...}."""
        keep: list[Any] = []
        modules: list[Any] = []
        layout = None
        pipeline = None
        extra: dict[str, Any] = {}
        self.messages.take()
        try:
            layout = self.pipeline_layout(p, keep)

            def module(variant: str) -> Any:
                m = self.shader_module(spirv[variant], keep)
                modules.append(m)
                return m

            if isinstance(p, GraphicsPipelineDesc):
                pipeline, seconds = create_graphics_pipeline(self, p, layout, module, keep, spec_types)
            elif isinstance(p, ComputePipelineDesc):
                pipeline, seconds = create_compute_pipeline(self, p, layout, module, keep,
                                                            spec_types.get(p.shader.variant, {}))
            elif isinstance(p, RTPipelineDesc):
                pipeline, seconds, extra = create_rt_pipeline(self, p, layout, module, keep)
            else:
                raise TypeError(p)
        finally:
            if pipeline is not None:
                lib.vkDestroyPipeline(self.device, pipeline, ffi.NULL)
            for m in modules:
                lib.vkDestroyShaderModule(self.device, m, ffi.NULL)
            if layout is not None:
                lib.vkDestroyPipelineLayout(self.device, layout, ffi.NULL)
        return {"seconds": seconds, "messages": self.messages.take(), **extra}

    def close(self) -> None:
        if self.device is not None:
            for h in self._set_layouts.values():
                lib.vkDestroyDescriptorSetLayout(self.device, h, ffi.NULL)
            self._set_layouts.clear()
        super().close()


def _binding_flags(b: BindingDesc) -> int:
    bits = 0
    for f in b.flags:
        bits |= enums.const(enums.BINDING_FLAGS[f])
    return bits
