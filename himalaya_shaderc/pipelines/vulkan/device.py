"""One Vulkan instance, physical device and logical device: the layer,
the device choice, and exactly the features and extensions asked for.

This module runs inside pipeline worker processes (see pool.py).
"""
from __future__ import annotations

import dataclasses
from typing import Any

from .. import enums
from ..features import FEATURE_STRUCTS, Needs
from . import vk14
from .api import array, check, cstr, ffi, lib, new, version

VALIDATION_LAYER = b"VK_LAYER_KHRONOS_validation"
API_VERSION_1_3 = (1 << 22) | (3 << 12)
SUBGROUP_BITS = {"basic": 1, "vote": 2, "arithmetic": 4, "ballot": 8, "shuffle": 16, "shuffle_relative": 32,
                 "clustered": 64, "quad": 128}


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


class Device:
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
                         f"({version(self.layer_version)}) predates 1.4: pipelines are checked at Vulkan 1.3, "
                         "with extensions instead of 1.4 core features")

    def open(self, needs: Needs) -> None:
        """Create the logical device with the supported part of ``needs``;
        ``unsupported`` names the rest. On a Vulkan 1.4 device, extensions
        that 1.4 made core are enabled as 1.4 features instead."""
        if self.api14:
            promoted = needs.extensions & vk14.PROMOTED_1_4.keys()
            needs = dataclasses.replace(needs, extensions=needs.extensions - promoted,
                                        features=needs.features | {vk14.PROMOTED_1_4[e] for e in promoted})
        # a negated requirement is asked about like a need, and never enabled
        asked = dataclasses.replace(needs, features=needs.features | {k for k in needs.probes if "." in k},
                                    extensions=needs.extensions | {k for k in needs.probes if k.startswith("VK_")})
        self.unsupported = self._unsupported(asked)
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
            layers.append(cstr(keep, VALIDATION_LAYER.decode()))
            self.layer_version = avail[VALIDATION_LAYER.decode()]
            if self.layer_version & ~0xFFF < vk14.API_VERSION_1_4:
                self.api_version = API_VERSION_1_3
            exts.append(cstr(keep, "VK_EXT_debug_utils"))
        app = new(keep, "VkApplicationInfo", "VK_STRUCTURE_TYPE_APPLICATION_INFO",
                  pApplicationName=cstr(keep, "himalaya-shaderc"), apiVersion=self.api_version)
        dbg = self._messenger_info()
        info = new(keep, "VkInstanceCreateInfo", "VK_STRUCTURE_TYPE_INSTANCE_CREATE_INFO",
                   pNext=dbg if validation else ffi.NULL, pApplicationInfo=app,
                   enabledLayerCount=len(layers), ppEnabledLayerNames=array(keep, "char*", layers),
                   enabledExtensionCount=len(exts), ppEnabledExtensionNames=array(keep, "char*", exts))
        out = ffi.new("VkInstance*")
        check("vkCreateInstance", lib.vkCreateInstance(info, ffi.NULL, out))
        self.instance = out[0]
        self.messenger = None
        if validation:
            fn = ffi.cast("PFN_vkCreateDebugUtilsMessengerEXT",
                          lib.vkGetInstanceProcAddr(self.instance, b"vkCreateDebugUtilsMessengerEXT"))
            m = ffi.new("VkDebugUtilsMessengerEXT*")
            check("vkCreateDebugUtilsMessengerEXT", fn(self.instance, dbg, ffi.NULL, m))
            self.messenger = m[0]

    def _messenger_info(self) -> Any:
        return new(self.keep, "VkDebugUtilsMessengerCreateInfoEXT",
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
        check("vkEnumeratePhysicalDevices", lib.vkEnumeratePhysicalDevices(self.instance, n, ffi.NULL))
        devs = ffi.new("VkPhysicalDevice[]", n[0])
        check("vkEnumeratePhysicalDevices", lib.vkEnumeratePhysicalDevices(self.instance, n, devs))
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
        drv = new(keep, "VkPhysicalDeviceDriverProperties", "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_DRIVER_PROPERTIES")
        mesh = new(keep, "VkPhysicalDeviceMeshShaderPropertiesEXT",
                   "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_MESH_SHADER_PROPERTIES_EXT", pNext=drv)
        rt = new(keep, "VkPhysicalDeviceRayTracingPipelinePropertiesKHR",
                 "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_TRACING_PIPELINE_PROPERTIES_KHR", pNext=mesh)
        v11 = new(keep, "VkPhysicalDeviceVulkan11Properties",
                  "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_1_PROPERTIES", pNext=rt)
        props = new(keep, "VkPhysicalDeviceProperties2", "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_PROPERTIES_2",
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
                "max_push_constants": lim.maxPushConstantsSize, "max_bound_sets": lim.maxBoundDescriptorSets,
                "limits": _limits(lim, mesh)}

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
            s = new(keep, ctype, stype, pNext=head)
            structs[key] = s
            head = s
        f2 = new(keep, "VkPhysicalDeviceFeatures2", "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_FEATURES_2", pNext=head)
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
        for name, n in needs.limits:
            have = self.info["limits"].get(name, 0)
            if have and n > have:   # 0: the device lacks the stage, which its feature says
                missing.add(f"limit:{name}:{n}")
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
        q = new(keep, "VkDeviceQueueCreateInfo", "VK_STRUCTURE_TYPE_DEVICE_QUEUE_CREATE_INFO",
                queueFamilyIndex=family, queueCount=1, pQueuePriorities=prio)
        names = [cstr(keep, e) for e in exts]
        info = new(keep, "VkDeviceCreateInfo", "VK_STRUCTURE_TYPE_DEVICE_CREATE_INFO", pNext=f2,
                   queueCreateInfoCount=1, pQueueCreateInfos=q, enabledExtensionCount=len(names),
                   ppEnabledExtensionNames=array(keep, "char*", names))
        out = ffi.new("VkDevice*")
        self.messages.take()
        check("vkCreateDevice", lib.vkCreateDevice(self.physical, info, ffi.NULL, out))
        self.device = out[0]
        self.enabled = {"features": sorted(feats), "extensions": exts,
                        "vulkan": version(min(self.api_version, self.info["api"]))[:-2]}
        if self.note:
            self.enabled["note"] = self.note
        self.device_messages = self.messages.take()

    def proc(self, name: str) -> Any:
        ptr = lib.vkGetDeviceProcAddr(self.device, name.encode())
        if ptr == ffi.NULL:
            raise RuntimeError(f"{name} is not available (its extension is not enabled)")
        return ffi.cast(f"PFN_{name}", ptr)

    def close(self) -> None:
        if self.device is not None:
            lib.vkDestroyDevice(self.device, ffi.NULL)
        if self.messenger is not None:
            fn = ffi.cast("PFN_vkDestroyDebugUtilsMessengerEXT",
                          lib.vkGetInstanceProcAddr(self.instance, b"vkDestroyDebugUtilsMessengerEXT"))
            fn(self.instance, self.messenger, ffi.NULL)
        lib.vkDestroyInstance(self.instance, ffi.NULL)


def _limits(lim: Any, mesh: Any) -> dict[str, int]:
    """The limits features.STAGE_LIMITS names, an array's elements as NAME[i]."""
    from ..features import STAGE_LIMITS

    out: dict[str, int] = {}
    for name in set(STAGE_LIMITS.values()):
        src = mesh if name.startswith(("maxMesh", "maxTask")) else lim
        v = getattr(src, name)
        if isinstance(v, int):
            out[name] = v
        else:
            out.update((f"{name}[{i}]", int(v[i])) for i in range(3))
    return out
