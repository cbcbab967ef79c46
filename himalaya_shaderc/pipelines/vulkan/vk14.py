"""Vulkan 1.4 structures the PyPI ``vulkan`` package (headers 1.3.275)
does not declare, in a cffi FFI of their own. They are chained into the
package's structs by address.

Layout and sType from the Vulkan 1.4 headers (vulkan_core.h 1.4.303).
"""
from __future__ import annotations

from typing import Any

import cffi

API_VERSION_1_4 = (1 << 22) | (4 << 12)
STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_4_FEATURES = 55
V14_FEATURES = ("globalPriorityQuery", "shaderSubgroupRotate", "shaderSubgroupRotateClustered",
                "shaderFloatControls2", "shaderExpectAssume", "rectangularLines", "bresenhamLines", "smoothLines",
                "stippledRectangularLines", "stippledBresenhamLines", "stippledSmoothLines",
                "vertexAttributeInstanceRateDivisor", "vertexAttributeInstanceRateZeroDivisor", "indexTypeUint8",
                "dynamicRenderingLocalRead", "maintenance5", "maintenance6", "pipelineProtectedAccess",
                "pipelineRobustness", "hostImageCopy", "pushDescriptor")
# device extensions that Vulkan 1.4 made core, with the feature that replaces enabling them
PROMOTED_1_4 = {"VK_KHR_push_descriptor": "v14.pushDescriptor",
                "VK_KHR_dynamic_rendering_local_read": "v14.dynamicRenderingLocalRead"}

ffi = cffi.FFI()
ffi.cdef("typedef struct VkPhysicalDeviceVulkan14Features { int sType; void* pNext; "
         + " ".join(f"uint32_t {f};" for f in V14_FEATURES) + " } VkPhysicalDeviceVulkan14Features;")


def new_features(keep: list[Any], next_address: int) -> tuple[Any, int]:
    """A zeroed VkPhysicalDeviceVulkan14Features whose pNext is
    ``next_address``; returns (struct, its address)."""
    s = ffi.new("VkPhysicalDeviceVulkan14Features*")
    s.sType = STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_4_FEATURES
    s.pNext = ffi.cast("void*", next_address)
    keep.append(s)
    return s, int(ffi.cast("uintptr_t", s))
