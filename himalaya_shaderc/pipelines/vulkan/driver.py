"""Vulkan through the PyPI ``vulkan`` package's raw cffi layer.

Only ``vulkan.ffi`` and ``vulkan.lib`` are used: the package's module-level
constants and struct helpers carry wrong sTypes and free embedded strings
early (see ../shared/notes/vulkan-python.md). Every struct is ``ffi.new``-ed
here and held in a per-call ``keep`` list until the create call returns.
KHR entry points come from vkGetDeviceProcAddr.

This module runs inside pipeline worker processes (see pool.py).
"""
from __future__ import annotations

import dataclasses
import struct
import time
from typing import Any, Callable

import vulkan as _vk

from .. import enums
from ..features import FEATURE_STRUCTS, Needs
from ..sbt import SBTError, SBTLimits, fill_sbt, layout_sbt
from . import vk14
from ..model import (BindingDesc, ComputePipelineDesc, GraphicsPipelineDesc, PipelineDesc, RTPipelineDesc,
                     SetLayoutDesc)

ffi: Any = _vk.ffi
lib: Any = _vk.lib

VALIDATION_LAYER = b"VK_LAYER_KHRONOS_validation"
API_VERSION_1_3 = (1 << 22) | (3 << 12)
SHADER_UNUSED = 0xFFFFFFFF
SUBGROUP_BITS = {"basic": 1, "vote": 2, "arithmetic": 4, "ballot": 8, "shuffle": 16, "shuffle_relative": 32,
                 "clustered": 64, "quad": 128}
DRIVER_NAMES = {13: "lavapipe", 4: "nvidia", 1: "amd", 3: "radv", 6: "intel", 7: "anv"}


class VulkanError(Exception):
    def __init__(self, call: str, result: int) -> None:
        super().__init__(f"{call} returned {_result_name(result)}")
        self.result = result


def _result_name(code: int) -> str:
    for name in dir(lib):
        if name.startswith("VK_") and not name.startswith("VK_STRUCTURE") and getattr(lib, name) == code:
            if name.startswith(("VK_SUCCESS", "VK_NOT_READY", "VK_TIMEOUT", "VK_INCOMPLETE", "VK_ERROR",
                                "VK_PIPELINE_COMPILE", "VK_OPERATION", "VK_THREAD")):
                return name
    return f"VkResult {code}"


def _check(call: str, result: int) -> None:
    if result != 0:
        raise VulkanError(call, result)


def _cstr(keep: list[Any], s: str) -> Any:
    c = ffi.new("char[]", s.encode())
    keep.append(c)
    return c


def _new(keep: list[Any], ctype: str, stype: str | None = None, **fields: Any) -> Any:
    p = ffi.new(ctype + "*")
    if stype:
        p.sType = getattr(lib, stype)
    for k, v in fields.items():
        setattr(p, k, v)
    keep.append(p)
    return p


def _array(keep: list[Any], ctype: str, items: list[Any]) -> Any:
    if not items:
        return ffi.NULL
    a = ffi.new(f"{ctype}[]", items)
    keep.append(a)
    return a


class Messages:
    """Collects validation-layer messages (warnings and errors only)."""

    def __init__(self) -> None:
        self.items: list[dict[str, str]] = []

    def callback(self, severity: int, types: int, data: Any, user: Any) -> int:
        try:
            vuid = ffi.string(data.pMessageIdName).decode("utf-8", "replace") if data.pMessageIdName else ""
            msg = ffi.string(data.pMessage).decode("utf-8", "replace") if data.pMessage else ""
        except Exception:   # a callback must never raise into the driver
            vuid, msg = "", "<unreadable message>"
        sev = "error" if severity & lib.VK_DEBUG_UTILS_MESSAGE_SEVERITY_ERROR_BIT_EXT else "warning"
        self.items.append({"severity": sev, "vuid": vuid, "message": msg})
        return 0

    def take(self) -> list[dict[str, str]]:
        out, self.items = self.items, []
        return out


class Driver:
    """One instance, one physical device, one logical device with exactly
    the features and extensions asked for (those the device supports)."""

    def __init__(self, device: str, validation: bool = True) -> None:
        self.keep: list[Any] = []
        self.messages = Messages()
        self._cb = ffi.callback("PFN_vkDebugUtilsMessengerCallbackEXT", self.messages.callback)
        self.validation = validation
        self.device = None
        self._instance(validation)
        self.physical, self.info = self._pick(device)
        # Vulkan 1.4 core features replace their extensions only where the
        # judge knows 1.4: validation layer 1.3.239 reports the 1.4 feature
        # struct as unknown and push descriptors as an extension not enabled.
        self.api14 = self.info["api"] >= vk14.API_VERSION_1_4 and self.api_version == vk14.API_VERSION_1_4
        self.note = ""
        if self.info["api"] >= vk14.API_VERSION_1_4 and not self.api14:
            self.note = (f"the device offers Vulkan {self.info['api_version']}, but the validation layer "
                         f"({_version(self.layer_version)}) predates 1.4: pipelines are checked at Vulkan 1.3, "
                         "with extensions instead of 1.4 core features")
        self._set_layouts: dict[SetLayoutDesc, Any] = {}

    def open(self, needs: Needs) -> None:
        """Create the logical device with the supported part of ``needs``;
        ``unsupported`` names the rest. On a Vulkan 1.4 device, extensions
        that 1.4 made core are enabled as 1.4 features instead."""
        if self.api14:
            promoted = needs.extensions & vk14.PROMOTED_1_4.keys()
            needs = dataclasses.replace(needs, extensions=needs.extensions - promoted,
                                        features=needs.features | {vk14.PROMOTED_1_4[e] for e in promoted})
        self.unsupported = self._unsupported(needs)
        self._device(needs)

    # ---------------------------------------------------------- instance
    def _instance(self, validation: bool) -> None:
        keep = self.keep
        layers = []
        exts = []
        self.layer_version = 0
        self.api_version = vk14.API_VERSION_1_4   # a device offering less is used at its own version
        if validation:
            avail = self._instance_layers()
            if VALIDATION_LAYER.decode() not in avail:
                raise RuntimeError("the Khronos validation layer (VK_LAYER_KHRONOS_validation) is not installed: "
                                   "apt-get install vulkan-validationlayers (scripts/setup.sh does)")
            layers.append(_cstr(keep, VALIDATION_LAYER.decode()))
            self.layer_version = avail[VALIDATION_LAYER.decode()]
            if self.layer_version & ~0xFFF < vk14.API_VERSION_1_4:
                self.api_version = API_VERSION_1_3
            exts.append(_cstr(keep, "VK_EXT_debug_utils"))
        app = _new(keep, "VkApplicationInfo", "VK_STRUCTURE_TYPE_APPLICATION_INFO",
                   pApplicationName=_cstr(keep, "himalaya-shaderc"), apiVersion=self.api_version)
        dbg = self._messenger_info()
        info = _new(keep, "VkInstanceCreateInfo", "VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO",
                    pNext=dbg if validation else ffi.NULL, pApplicationInfo=app,
                    enabledLayerCount=len(layers), ppEnabledLayerNames=_array(keep, "char*", layers),
                    enabledExtensionCount=len(exts), ppEnabledExtensionNames=_array(keep, "char*", exts))
        out = ffi.new("VkInstance*")
        _check("vkCreateInstance", lib.vkCreateInstance(info, ffi.NULL, out))
        self.instance = out[0]
        self.messenger = None
        if validation:
            fn = ffi.cast("PFN_vkCreateDebugUtilsMessengerEXT",
                          lib.vkGetInstanceProcAddr(self.instance, b"vkCreateDebugUtilsMessengerEXT"))
            m = ffi.new("VkDebugUtilsMessengerEXT*")
            _check("vkCreateDebugUtilsMessengerEXT", fn(self.instance, dbg, ffi.NULL, m))
            self.messenger = m[0]

    def _messenger_info(self) -> Any:
        return _new(self.keep, "VkDebugUtilsMessengerCreateInfoEXT",
                    "VK_STRUCTURE_TYPE_DEBUG_UTILS_MESSENGER_CREATE_INFO_EXT",
                    messageSeverity=lib.VK_DEBUG_UTILS_MESSAGE_SEVERITY_WARNING_BIT_EXT
                    | lib.VK_DEBUG_UTILS_MESSAGE_SEVERITY_ERROR_BIT_EXT,
                    messageType=lib.VK_DEBUG_UTILS_MESSAGE_TYPE_GENERAL_BIT_EXT
                    | lib.VK_DEBUG_UTILS_MESSAGE_TYPE_VALIDATION_BIT_EXT,
                    pfnUserCallback=self._cb)

    @staticmethod
    def _instance_layers() -> dict[str, int]:
        """Installed instance layers -> the Vulkan version each was written for."""
        n = ffi.new("uint32_t*")
        lib.vkEnumerateInstanceLayerProperties(n, ffi.NULL)
        props = ffi.new("VkLayerProperties[]", n[0])
        lib.vkEnumerateInstanceLayerProperties(n, props)
        return {ffi.string(props[i].layerName).decode(): props[i].specVersion for i in range(n[0])}

    # ---------------------------------------------------------- device pick
    def _pick(self, want: str) -> tuple[Any, dict[str, Any]]:
        n = ffi.new("uint32_t*")
        _check("vkEnumeratePhysicalDevices", lib.vkEnumeratePhysicalDevices(self.instance, n, ffi.NULL))
        devs = ffi.new("VkPhysicalDevice[]", n[0])
        _check("vkEnumeratePhysicalDevices", lib.vkEnumeratePhysicalDevices(self.instance, n, devs))
        found = []
        for i in range(n[0]):
            found.append((devs[i], self._describe(devs[i])))
        if not found:
            raise RuntimeError("no Vulkan device found: install mesa-vulkan-drivers (lavapipe) from "
                               "bookworm-backports (scripts/setup.sh does)")
        if want == "lavapipe":
            match = [f for f in found if f[1]["driver_id"] == lib.VK_DRIVER_ID_MESA_LLVMPIPE]
        elif want == "auto":
            order = {lib.VK_PHYSICAL_DEVICE_TYPE_DISCRETE_GPU: 0, lib.VK_PHYSICAL_DEVICE_TYPE_INTEGRATED_GPU: 1,
                     lib.VK_PHYSICAL_DEVICE_TYPE_VIRTUAL_GPU: 2, lib.VK_PHYSICAL_DEVICE_TYPE_CPU: 3}
            match = sorted(found, key=lambda f: order.get(f[1]["type"], 4))
        else:
            w = want.lower()
            match = [f for f in found if w in f[1]["device_name"].lower() or w == f[1]["driver_name"].lower()
                     or w in f[1]["driver_name"].lower()]
        if not match:
            names = ", ".join(f"{f[1]['device_name']} ({f[1]['driver_name']})" for f in found)
            raise RuntimeError(f"no Vulkan device matches '{want}'; found: {names}")
        return match[0]

    def _describe(self, pd: Any) -> dict[str, Any]:
        keep: list[Any] = []
        drv = _new(keep, "VkPhysicalDeviceDriverProperties", "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_DRIVER_PROPERTIES")
        rt = _new(keep, "VkPhysicalDeviceRayTracingPipelinePropertiesKHR",
                  "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_TRACING_PIPELINE_PROPERTIES_KHR", pNext=drv)
        v11 = _new(keep, "VkPhysicalDeviceVulkan11Properties",
                   "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_1_PROPERTIES", pNext=rt)
        props = _new(keep, "VkPhysicalDeviceProperties2", "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2",
                     pNext=v11)
        lib.vkGetPhysicalDeviceProperties2(pd, props)
        p = props.properties
        lim = p.limits
        return {"device_name": ffi.string(p.deviceName).decode(), "type": p.deviceType,
                "driver_id": drv.driverID, "driver_name": ffi.string(drv.driverName).decode(),
                "driver_info": ffi.string(drv.driverInfo).decode(), "driver_version": p.driverVersion,
                "api_version": "%d.%d.%d" % (p.apiVersion >> 22, (p.apiVersion >> 12) & 0x3FF, p.apiVersion & 0xFFF),
                "api": p.apiVersion & ~0xFFF,
                "vendor_id": p.vendorID, "device_id": p.deviceID,
                "sbt": {"handle_size": rt.shaderGroupHandleSize, "handle_alignment": rt.shaderGroupHandleAlignment,
                        "base_alignment": rt.shaderGroupBaseAlignment, "max_stride": rt.maxShaderGroupStride,
                        "max_recursion": rt.maxRayRecursionDepth},
                "subgroup": {"stages": v11.subgroupSupportedStages, "ops": v11.subgroupSupportedOperations},
                "samples": {"color": lim.framebufferColorSampleCounts, "depth": lim.framebufferDepthSampleCounts,
                            "stencil": lim.framebufferStencilSampleCounts},
                "max_push_constants": lim.maxPushConstantsSize, "max_bound_sets": lim.maxBoundDescriptorSets}

    # ---------------------------------------------------------- features
    def _extensions(self) -> set[str]:
        n = ffi.new("uint32_t*")
        lib.vkEnumerateDeviceExtensionProperties(self.physical, ffi.NULL, n, ffi.NULL)
        props = ffi.new("VkExtensionProperties[]", n[0])
        lib.vkEnumerateDeviceExtensionProperties(self.physical, ffi.NULL, n, props)
        return {ffi.string(props[i].extensionName).decode() for i in range(n[0])}

    def _feature_chain(self, keys: set[str], keep: list[Any]) -> tuple[Any, dict[str, Any]]:
        structs: dict[str, Any] = {}
        head = ffi.NULL
        for key in sorted(keys):
            if key == "v14":
                s, address = vk14.new_features(keep, int(ffi.cast("uintptr_t", head)))
                structs[key] = s
                head = ffi.cast("void*", address)
                continue
            ctype, stype, _ = FEATURE_STRUCTS[key]
            s = _new(keep, ctype, stype, pNext=head)
            structs[key] = s
            head = s
        f2 = _new(keep, "VkPhysicalDeviceFeatures2", "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_FEATURES_2", pNext=head)
        structs["core"] = f2.features
        return f2, structs

    def _unsupported(self, needs: Needs) -> set[str]:
        self.device_extensions = self._extensions()
        missing = {e for e in needs.extensions if e not in self.device_extensions}
        keys = {f.split(".", 1)[0] for f in needs.features} - {"core"}
        keys = {k for k in keys if (FEATURE_STRUCTS[k][2] is None or FEATURE_STRUCTS[k][2] in self.device_extensions)
                and (k != "v14" or self.api14)}
        keep: list[Any] = []
        f2, structs = self._feature_chain(keys, keep)
        lib.vkGetPhysicalDeviceFeatures2(self.physical, f2)
        for f in needs.features:
            key, member = f.split(".", 1)
            s = structs.get(key)
            if s is None or not hasattr(s, member) or not getattr(s, member):
                missing.add(f)
        sub = self.info["subgroup"]
        for so in needs.subgroup_ops:
            stage, op = so.split(":")
            bit = enums.stage_bits((stage,))
            if not (sub["stages"] & bit) or not (sub["ops"] & SUBGROUP_BITS[op]):
                missing.add(f"subgroup:{stage}:{op}")
        for kind, n in needs.sample_counts:
            if not self.info["samples"][kind] & n:
                missing.add(f"samples:{kind}:{n}")
        bits = {"color": lib.VK_FORMAT_FEATURE_COLOR_ATTACHMENT_BIT,
                "depth_stencil": lib.VK_FORMAT_FEATURE_DEPTH_STENCIL_ATTACHMENT_BIT}
        for usage, fmt in needs.formats:
            fp = ffi.new("VkFormatProperties*")
            lib.vkGetPhysicalDeviceFormatProperties(self.physical, enums.value("VK_FORMAT_", fmt), fp)
            if not fp.optimalTilingFeatures & bits[usage]:
                missing.add(f"format:{usage}:{fmt}")
        for depth in needs.ray_recursion:
            if depth > self.info["sbt"]["max_recursion"]:
                missing.add(f"ray_recursion:{depth}")
        return missing

    def _device(self, needs: Needs) -> None:
        keep = self.keep
        feats = {f for f in needs.features if f not in self.unsupported}
        exts = sorted(e for e in needs.extensions if e not in self.unsupported)
        keys = {f.split(".", 1)[0] for f in feats} - {"core"}
        f2, structs = self._feature_chain(keys, keep)
        for f in feats:
            key, member = f.split(".", 1)
            setattr(structs[key], member, 1)
        n = ffi.new("uint32_t*")
        lib.vkGetPhysicalDeviceQueueFamilyProperties(self.physical, n, ffi.NULL)
        fams = ffi.new("VkQueueFamilyProperties[]", n[0])
        lib.vkGetPhysicalDeviceQueueFamilyProperties(self.physical, n, fams)
        family = next((i for i in range(n[0]) if fams[i].queueFlags & lib.VK_QUEUE_GRAPHICS_BIT), 0)
        prio = ffi.new("float[]", [1.0])
        keep.append(prio)
        q = _new(keep, "VkDeviceQueueCreateInfo", "VK_STRUCTURE_TYPE_DEVICE_QUEUE_CREATE_INFO",
                 queueFamilyIndex=family, queueCount=1, pQueuePriorities=prio)
        names = [_cstr(keep, e) for e in exts]
        info = _new(keep, "VkDeviceCreateInfo", "VK_STRUCTURE_TYPE_DEVICE_CREATE_INFO", pNext=f2,
                    queueCreateInfoCount=1, pQueueCreateInfos=q, enabledExtensionCount=len(names),
                    ppEnabledExtensionNames=_array(keep, "char*", names))
        out = ffi.new("VkDevice*")
        self.messages.take()
        _check("vkCreateDevice", lib.vkCreateDevice(self.physical, info, ffi.NULL, out))
        self.device = out[0]
        self.enabled = {"features": sorted(feats), "extensions": exts,
                        "vulkan": _version(min(self.api_version, self.info["api"]))[:-2]}
        if self.note:
            self.enabled["note"] = self.note
        self.device_messages = self.messages.take()

    def proc(self, name: str) -> Any:
        ptr = lib.vkGetDeviceProcAddr(self.device, name.encode())
        if ptr == ffi.NULL:
            raise RuntimeError(f"{name} is not available (its extension is not enabled)")
        return ffi.cast(f"PFN_{name}", ptr)

    # ---------------------------------------------------------- layouts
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
        flag_info = _new(keep, "VkDescriptorSetLayoutBindingFlagsCreateInfo",
                         "VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_BINDING_FLAGS_CREATE_INFO",
                         bindingCount=len(desc.bindings), pBindingFlags=flags)
        create_flags = 0
        if desc.push_descriptor:
            create_flags |= lib.VK_DESCRIPTOR_SET_LAYOUT_CREATE_PUSH_DESCRIPTOR_BIT_KHR
        if desc.update_after_bind:
            create_flags |= lib.VK_DESCRIPTOR_SET_LAYOUT_CREATE_UPDATE_AFTER_BIND_POOL_BIT
        info = _new(keep, "VkDescriptorSetLayoutCreateInfo", "VK_STRUCTURE_TYPE_DESCRIPTOR_SET_LAYOUT_CREATE_INFO",
                    pNext=flag_info, flags=create_flags, bindingCount=len(desc.bindings), pBindings=bindings)
        out = ffi.new("VkDescriptorSetLayout*")
        _check("vkCreateDescriptorSetLayout", lib.vkCreateDescriptorSetLayout(self.device, info, ffi.NULL, out))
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
        info = _new(keep, "VkPipelineLayoutCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_LAYOUT_CREATE_INFO",
                    setLayoutCount=len(sets), pSetLayouts=_array(keep, "VkDescriptorSetLayout", sets),
                    pushConstantRangeCount=len(p.push_constants), pPushConstantRanges=ranges)
        out = ffi.new("VkPipelineLayout*")
        _check("vkCreatePipelineLayout", lib.vkCreatePipelineLayout(self.device, info, ffi.NULL, out))
        return out[0]

    def shader_module(self, spirv: bytes, keep: list[Any]) -> Any:
        code = ffi.from_buffer("uint32_t[]", spirv)
        keep.append(code)
        info = _new(keep, "VkShaderModuleCreateInfo", "VK_STRUCTURE_TYPE_SHADER_MODULE_CREATE_INFO",
                    codeSize=len(spirv), pCode=code)
        out = ffi.new("VkShaderModule*")
        _check("vkCreateShaderModule", lib.vkCreateShaderModule(self.device, info, ffi.NULL, out))
        return out[0]

    # ---------------------------------------------------------- pipelines
    def create(self, p: PipelineDesc, spirv: dict[str, bytes], spec_types: dict[int, str]) -> dict[str, Any]:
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
                pipeline, seconds = self._graphics(p, layout, module, keep)
            elif isinstance(p, ComputePipelineDesc):
                pipeline, seconds = self._compute(p, layout, module, keep, spec_types)
            elif isinstance(p, RTPipelineDesc):
                pipeline, seconds, extra = self._rt(p, layout, module, keep)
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

    @staticmethod
    def _stage(keep: list[Any], s: Any, stage: str, module: Any, spec: Any = ffi.NULL) -> None:
        s.sType = lib.VK_STRUCTURE_TYPE_PIPELINE_SHADER_STAGE_CREATE_INFO
        s.stage = enums.stage_bits((stage,))
        s.module = module
        s.pName = _cstr(keep, "main")
        s.pSpecializationInfo = spec

    def _graphics(self, p: GraphicsPipelineDesc, layout: Any, module: Callable[[str], Any],
                  keep: list[Any]) -> tuple[Any, float]:
        shaders = [("vertex", p.vertex)] + ([("fragment", p.fragment)] if p.fragment else [])
        stages = ffi.new("VkPipelineShaderStageCreateInfo[]", len(shaders))
        keep.append(stages)
        for i, (stage, ref) in enumerate(shaders):
            self._stage(keep, stages[i], stage, module(ref.variant))
        vb = ffi.new("VkVertexInputBindingDescription[]", max(1, len(p.vertex_bindings)))
        va = ffi.new("VkVertexInputAttributeDescription[]", max(1, len(p.vertex_attributes)))
        keep += [vb, va]
        for i, b in enumerate(p.vertex_bindings):
            vb[i].binding, vb[i].stride = b.binding, b.stride
            vb[i].inputRate = lib.VK_VERTEX_INPUT_RATE_INSTANCE if b.input_rate == "instance" else lib.VK_VERTEX_INPUT_RATE_VERTEX
        for i, a in enumerate(p.vertex_attributes):
            va[i].location, va[i].binding, va[i].offset = a.location, a.binding, a.offset
            va[i].format = enums.value("VK_FORMAT_", a.format)
        vi = _new(keep, "VkPipelineVertexInputStateCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_VERTEX_INPUT_STATE_CREATE_INFO",
                  vertexBindingDescriptionCount=len(p.vertex_bindings), pVertexBindingDescriptions=vb,
                  vertexAttributeDescriptionCount=len(p.vertex_attributes), pVertexAttributeDescriptions=va)
        ia = _new(keep, "VkPipelineInputAssemblyStateCreateInfo",
                  "VK_STRUCTURE_TYPE_PIPELINE_INPUT_ASSEMBLY_STATE_CREATE_INFO",
                  topology=enums.value("VK_PRIMITIVE_TOPOLOGY_", p.topology))
        viewport = _new(keep, "VkViewport", None, x=0.0, y=0.0, width=1.0, height=1.0, minDepth=0.0, maxDepth=1.0)
        scissor = _new(keep, "VkRect2D")
        scissor.extent.width = scissor.extent.height = 1
        with_count = "viewport_with_count" in p.dynamic_states
        vp = _new(keep, "VkPipelineViewportStateCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_VIEWPORT_STATE_CREATE_INFO",
                  viewportCount=0 if with_count else 1, pViewports=viewport,
                  scissorCount=0 if "scissor_with_count" in p.dynamic_states else 1, pScissors=scissor)
        rs = _new(keep, "VkPipelineRasterizationStateCreateInfo",
                  "VK_STRUCTURE_TYPE_PIPELINE_RASTERIZATION_STATE_CREATE_INFO",
                  polygonMode=enums.value("VK_POLYGON_MODE_", p.polygon_mode),
                  cullMode=enums.value("VK_CULL_MODE_", p.cull_mode),
                  frontFace=enums.value("VK_FRONT_FACE_", p.front_face),
                  depthBiasEnable=int(p.depth_bias is not None), lineWidth=1.0)
        if p.depth_bias is not None:
            rs.depthBiasConstantFactor = p.depth_bias.constant
            rs.depthBiasSlopeFactor = p.depth_bias.slope
            rs.depthBiasClamp = p.depth_bias.clamp
        ms = _new(keep, "VkPipelineMultisampleStateCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_MULTISAMPLE_STATE_CREATE_INFO",
                  rasterizationSamples=p.samples)
        ds = _new(keep, "VkPipelineDepthStencilStateCreateInfo",
                  "VK_STRUCTURE_TYPE_PIPELINE_DEPTH_STENCIL_STATE_CREATE_INFO",
                  depthTestEnable=int(p.depth_test), depthWriteEnable=int(p.depth_write),
                  depthCompareOp=enums.value("VK_COMPARE_OP_", p.depth_compare_op), maxDepthBounds=1.0)
        att = ffi.new("VkPipelineColorBlendAttachmentState[]", max(1, len(p.blend)))
        keep.append(att)
        for i, b in enumerate(p.blend):
            att[i].blendEnable = int(b.enable)
            att[i].srcColorBlendFactor = enums.value("VK_BLEND_FACTOR_", b.src_color)
            att[i].dstColorBlendFactor = enums.value("VK_BLEND_FACTOR_", b.dst_color)
            att[i].colorBlendOp = enums.value("VK_BLEND_OP_", b.color_op)
            att[i].srcAlphaBlendFactor = enums.value("VK_BLEND_FACTOR_", b.src_alpha)
            att[i].dstAlphaBlendFactor = enums.value("VK_BLEND_FACTOR_", b.dst_alpha)
            att[i].alphaBlendOp = enums.value("VK_BLEND_OP_", b.alpha_op)
            att[i].colorWriteMask = sum({"r": 1, "g": 2, "b": 4, "a": 8}[c] for c in b.write_mask)
        cb = _new(keep, "VkPipelineColorBlendStateCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_COLOR_BLEND_STATE_CREATE_INFO",
                  attachmentCount=len(p.blend), pAttachments=att)
        dyn_values = [enums.value("VK_DYNAMIC_STATE_", d) for d in p.dynamic_states]
        dyn = _new(keep, "VkPipelineDynamicStateCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_DYNAMIC_STATE_CREATE_INFO",
                   dynamicStateCount=len(dyn_values), pDynamicStates=_array(keep, "VkDynamicState", dyn_values))
        formats = [enums.value("VK_FORMAT_", f) for f in p.color_formats]
        rendering = _new(keep, "VkPipelineRenderingCreateInfo", "VK_STRUCTURE_TYPE_PIPELINE_RENDERING_CREATE_INFO",
                         colorAttachmentCount=len(formats), pColorAttachmentFormats=_array(keep, "VkFormat", formats),
                         depthAttachmentFormat=enums.value("VK_FORMAT_", p.depth_format),
                         stencilAttachmentFormat=enums.value("VK_FORMAT_", p.stencil_format))
        info = _new(keep, "VkGraphicsPipelineCreateInfo", "VK_STRUCTURE_TYPE_GRAPHICS_PIPELINE_CREATE_INFO",
                    pNext=rendering, stageCount=len(shaders), pStages=stages, pVertexInputState=vi,
                    pInputAssemblyState=ia, pViewportState=vp, pRasterizationState=rs, pMultisampleState=ms,
                    pDepthStencilState=ds, pColorBlendState=cb, pDynamicState=dyn, layout=layout)
        return _timed_create("vkCreateGraphicsPipelines", lib.vkCreateGraphicsPipelines, self.device, ffi.NULL, 1,
                             info)

    def _compute(self, p: ComputePipelineDesc, layout: Any, module: Callable[[str], Any], keep: list[Any],
                 spec_types: dict[int, str]) -> tuple[Any, float]:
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
            spec = _new(keep, "VkSpecializationInfo", None, mapEntryCount=len(p.specialization), pMapEntries=entries,
                        dataSize=len(data), pData=buf)
        info = _new(keep, "VkComputePipelineCreateInfo", "VK_STRUCTURE_TYPE_COMPUTE_PIPELINE_CREATE_INFO", layout=layout)
        self._stage(keep, info.stage, "compute", module(p.shader.variant), spec)
        return _timed_create("vkCreateComputePipelines", lib.vkCreateComputePipelines, self.device, ffi.NULL, 1,
                             info)

    def _rt(self, p: RTPipelineDesc, layout: Any, module: Callable[[str], Any],
            keep: list[Any]) -> tuple[Any, float, dict[str, Any]]:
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
            self._stage(keep, stages[i], stage, module(variant))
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
        info = _new(keep, "VkRayTracingPipelineCreateInfoKHR", "VK_STRUCTURE_TYPE_RAY_TRACING_PIPELINE_CREATE_INFO_KHR",
                    stageCount=len(order), pStages=stages, groupCount=n_groups, pGroups=groups,
                    maxPipelineRayRecursionDepth=p.max_recursion_depth, layout=layout)
        pipeline, seconds = _timed_create("vkCreateRayTracingPipelinesKHR", self.proc("vkCreateRayTracingPipelinesKHR"),
                                          self.device, ffi.NULL, ffi.NULL, 1, info)
        try:
            sbt = self._sbt(pipeline, p, n_groups)
        except BaseException:
            lib.vkDestroyPipeline(self.device, pipeline, ffi.NULL)
            raise
        return pipeline, seconds, {"sbt": sbt}

    def _sbt(self, pipeline: Any, p: RTPipelineDesc, n_groups: int) -> dict[str, Any]:
        lim = self.info["sbt"]
        limits = SBTLimits(lim["handle_size"], lim["handle_alignment"], lim["base_alignment"], lim["max_stride"])
        layout = layout_sbt(limits, 1, len(p.miss), len(p.hit_groups), len(p.callable))
        size = limits.handle_size * n_groups
        handles = ffi.new("char[]", size)
        get = self.proc("vkGetRayTracingShaderGroupHandlesKHR")
        _check("vkGetRayTracingShaderGroupHandlesKHR", get(self.device, pipeline, 0, n_groups, size, handles))
        table = fill_sbt(layout, bytes(ffi.buffer(handles, size)), limits.handle_size)
        keep: list[Any] = []
        alloc = layout.total_size + limits.base_alignment   # room to align the start address
        binfo = _new(keep, "VkBufferCreateInfo", "VK_STRUCTURE_TYPE_BUFFER_CREATE_INFO", size=alloc,
                     usage=lib.VK_BUFFER_USAGE_SHADER_BINDING_TABLE_BIT_KHR
                     | lib.VK_BUFFER_USAGE_SHADER_DEVICE_ADDRESS_BIT)
        buf = ffi.new("VkBuffer*")
        _check("vkCreateBuffer", lib.vkCreateBuffer(self.device, binfo, ffi.NULL, buf))
        mem = ffi.new("VkDeviceMemory*")
        try:
            req = ffi.new("VkMemoryRequirements*")
            lib.vkGetBufferMemoryRequirements(self.device, buf[0], req)
            mprops = ffi.new("VkPhysicalDeviceMemoryProperties*")
            lib.vkGetPhysicalDeviceMemoryProperties(self.physical, mprops)
            want = lib.VK_MEMORY_PROPERTY_HOST_VISIBLE_BIT | lib.VK_MEMORY_PROPERTY_HOST_COHERENT_BIT
            mtype = next(i for i in range(mprops.memoryTypeCount) if req.memoryTypeBits & (1 << i)
                         and mprops.memoryTypes[i].propertyFlags & want == want)
            flags = _new(keep, "VkMemoryAllocateFlagsInfo", "VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_FLAGS_INFO",
                         flags=lib.VK_MEMORY_ALLOCATE_DEVICE_ADDRESS_BIT)
            ainfo = _new(keep, "VkMemoryAllocateInfo", "VK_STRUCTURE_TYPE_MEMORY_ALLOCATE_INFO", pNext=flags,
                         allocationSize=req.size, memoryTypeIndex=mtype)
            _check("vkAllocateMemory", lib.vkAllocateMemory(self.device, ainfo, ffi.NULL, mem))
            _check("vkBindBufferMemory", lib.vkBindBufferMemory(self.device, buf[0], mem[0], 0))
            dinfo = _new(keep, "VkBufferDeviceAddressInfo", "VK_STRUCTURE_TYPE_BUFFER_DEVICE_ADDRESS_INFO",
                         buffer=buf[0])
            address = lib.vkGetBufferDeviceAddress(self.device, dinfo)
            pad = (-address) % limits.base_alignment
            ptr = ffi.new("void**")
            _check("vkMapMemory", lib.vkMapMemory(self.device, mem[0], 0, alloc, 0, ptr))
            ffi.memmove(ffi.cast("char*", ptr[0]) + pad, table, len(table))
            lib.vkUnmapMemory(self.device, mem[0])
            start = address + pad
            regions = layout.to_json()
            for r in layout.regions:
                if r.count and (start + r.offset) % limits.base_alignment:
                    raise SBTError(f"{r.name} region address is not aligned to {limits.base_alignment}")
                regions[r.name]["address"] = hex(start + r.offset) if r.count else "0x0"
            return {"limits": lim, "regions": regions, "bytes": layout.total_size}
        finally:
            lib.vkDestroyBuffer(self.device, buf[0], ffi.NULL)
            if mem[0] != ffi.NULL:
                lib.vkFreeMemory(self.device, mem[0], ffi.NULL)

    def close(self) -> None:
        if self.device is not None:
            for h in self._set_layouts.values():
                lib.vkDestroyDescriptorSetLayout(self.device, h, ffi.NULL)
            self._set_layouts.clear()
            lib.vkDestroyDevice(self.device, ffi.NULL)
        if self.messenger is not None:
            fn = ffi.cast("PFN_vkDestroyDebugUtilsMessengerEXT",
                          lib.vkGetInstanceProcAddr(self.instance, b"vkDestroyDebugUtilsMessengerEXT"))
            fn(self.instance, self.messenger, ffi.NULL)
        lib.vkDestroyInstance(self.instance, ffi.NULL)


def _version(v: int) -> str:
    return f"{v >> 22}.{(v >> 12) & 0x3FF}.{v & 0xFFF}"


def _timed_create(name: str, fn: Any, *args: Any) -> tuple[Any, float]:
    """Call a vkCreate*Pipelines entry point for one pipeline (``args`` up
    to its create info); returns (pipeline, seconds inside the driver)."""
    out = ffi.new("VkPipeline*")
    t = time.perf_counter()
    r = fn(*args, ffi.NULL, out)
    seconds = time.perf_counter() - t
    _check(name, r)
    return out[0], seconds


def _binding_flags(b: BindingDesc) -> int:
    bits = 0
    for f in b.flags:
        bits |= enums.const(enums.BINDING_FLAGS[f])
    return bits


def _pack_spec(v: int | float | bool, shader_type: str) -> bytes:
    wide = shader_type in ("int64_t", "uint64_t", "double")
    if isinstance(v, bool):
        return struct.pack("<I", int(v))
    if isinstance(v, float) or shader_type in ("float", "double"):
        return struct.pack("<d" if wide else "<f", float(v))
    if wide:
        return struct.pack("<q" if v < 0 else "<Q", v)
    return struct.pack("<i" if v < 0 else "<I", v)
