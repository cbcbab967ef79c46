"""Which device features and extensions a pipeline needs.

Derived from two places only: the SPIR-V capabilities of its shaders (and
whether they rely on scalar block layout), and its description (dynamic
states, descriptor binding flags, push descriptors, ray tracing). A
raster-only scene therefore never asks for ray tracing.

Features are named ``<struct>.<member>``; the struct keys are in
``FEATURE_STRUCTS``. ``core`` is VkPhysicalDeviceFeatures.
"""
from __future__ import annotations

import dataclasses
import functools
import re

from . import enums
from .reflect import Reflection
from .model import GraphicsPipelineDesc, PipelineDesc, RTPipelineDesc

# struct key -> (C type, sType constant, extension that provides it or None for core)
FEATURE_STRUCTS: dict[str, tuple[str, str, str | None]] = {
    "v11": ("VkPhysicalDeviceVulkan11Features", "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_1_FEATURES", None),
    "v12": ("VkPhysicalDeviceVulkan12Features", "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_2_FEATURES", None),
    "v13": ("VkPhysicalDeviceVulkan13Features", "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VULKAN_1_3_FEATURES", None),
    # not in the vulkan package's headers: declared in vulkan/vk14.py, only on Vulkan 1.4 devices
    "v14": ("VkPhysicalDeviceVulkan14Features", "", None),
    "rtp": ("VkPhysicalDeviceRayTracingPipelineFeaturesKHR",
            "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_TRACING_PIPELINE_FEATURES_KHR", "VK_KHR_ray_tracing_pipeline"),
    "as": ("VkPhysicalDeviceAccelerationStructureFeaturesKHR",
           "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_ACCELERATION_STRUCTURE_FEATURES_KHR", "VK_KHR_acceleration_structure"),
    "rq": ("VkPhysicalDeviceRayQueryFeaturesKHR", "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_QUERY_FEATURES_KHR",
           "VK_KHR_ray_query"),
    "pos_fetch": ("VkPhysicalDeviceRayTracingPositionFetchFeaturesKHR",
                  "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_RAY_TRACING_POSITION_FETCH_FEATURES_KHR",
                  "VK_KHR_ray_tracing_position_fetch"),
    "eds2": ("VkPhysicalDeviceExtendedDynamicState2FeaturesEXT",
             "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_EXTENDED_DYNAMIC_STATE_2_FEATURES_EXT",
             "VK_EXT_extended_dynamic_state2"),
    "eds3": ("VkPhysicalDeviceExtendedDynamicState3FeaturesEXT",
             "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_EXTENDED_DYNAMIC_STATE_3_FEATURES_EXT",
             "VK_EXT_extended_dynamic_state3"),
    "vertex_input": ("VkPhysicalDeviceVertexInputDynamicStateFeaturesEXT",
                     "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_VERTEX_INPUT_DYNAMIC_STATE_FEATURES_EXT",
                     "VK_EXT_vertex_input_dynamic_state"),
    "mesh": ("VkPhysicalDeviceMeshShaderFeaturesEXT", "VK_STRUCTURE_TYPE_PHYSICAL_DEVICE_MESH_SHADER_FEATURES_EXT",
             "VK_EXT_mesh_shader"),
}

RT_EXTENSIONS = ("VK_KHR_ray_tracing_pipeline", "VK_KHR_acceleration_structure", "VK_KHR_deferred_host_operations")

CAPABILITY_NEEDS: dict[str, tuple[str, ...]] = {
    "Geometry": ("core.geometryShader",), "Tessellation": ("core.tessellationShader",),
    "Float64": ("core.shaderFloat64",), "Int64": ("core.shaderInt64",), "Int16": ("core.shaderInt16",),
    "Int8": ("v12.shaderInt8",), "Float16": ("v12.shaderFloat16",),
    "Int64Atomics": ("v12.shaderBufferInt64Atomics",),
    "ImageCubeArray": ("core.imageCubeArray",), "SampledCubeArray": ("core.imageCubeArray",),
    "SampleRateShading": ("core.sampleRateShading",), "InterpolationFunction": ("core.sampleRateShading",),
    "StorageImageExtendedFormats": ("core.shaderStorageImageExtendedFormats",),
    "StorageImageReadWithoutFormat": ("core.shaderStorageImageReadWithoutFormat",),
    "StorageImageWriteWithoutFormat": ("core.shaderStorageImageWriteWithoutFormat",),
    "StorageImageMultisample": ("core.shaderStorageImageMultisample",),
    "ClipDistance": ("core.shaderClipDistance",), "CullDistance": ("core.shaderCullDistance",),
    "MultiViewport": ("core.multiViewport",), "SparseResidency": ("core.shaderResourceResidency",),
    "MinLod": ("core.shaderResourceMinLod",), "ImageGatherExtended": ("core.shaderImageGatherExtended",),
    "UniformBufferArrayDynamicIndexing": ("core.shaderUniformBufferArrayDynamicIndexing",),
    "SampledImageArrayDynamicIndexing": ("core.shaderSampledImageArrayDynamicIndexing",),
    "StorageBufferArrayDynamicIndexing": ("core.shaderStorageBufferArrayDynamicIndexing",),
    "StorageImageArrayDynamicIndexing": ("core.shaderStorageImageArrayDynamicIndexing",),
    "DrawParameters": ("v11.shaderDrawParameters",), "MultiView": ("v11.multiview",),
    "StorageBuffer16BitAccess": ("v11.storageBuffer16BitAccess",),
    "UniformAndStorageBuffer16BitAccess": ("v11.uniformAndStorageBuffer16BitAccess",),
    "StoragePushConstant16": ("v11.storagePushConstant16",),
    "StorageInputOutput16": ("v11.storageInputOutput16",),
    "StorageBuffer8BitAccess": ("v12.storageBuffer8BitAccess",),
    "UniformAndStorageBuffer8BitAccess": ("v12.uniformAndStorageBuffer8BitAccess",),
    "StoragePushConstant8": ("v12.storagePushConstant8",),
    "RuntimeDescriptorArray": ("v12.runtimeDescriptorArray",),
    "InputAttachmentArrayDynamicIndexing": ("v12.shaderInputAttachmentArrayDynamicIndexing",),
    "UniformTexelBufferArrayDynamicIndexing": ("v12.shaderUniformTexelBufferArrayDynamicIndexing",),
    "StorageTexelBufferArrayDynamicIndexing": ("v12.shaderStorageTexelBufferArrayDynamicIndexing",),
    "UniformBufferArrayNonUniformIndexing": ("v12.shaderUniformBufferArrayNonUniformIndexing",),
    "SampledImageArrayNonUniformIndexing": ("v12.shaderSampledImageArrayNonUniformIndexing",),
    "StorageBufferArrayNonUniformIndexing": ("v12.shaderStorageBufferArrayNonUniformIndexing",),
    "StorageImageArrayNonUniformIndexing": ("v12.shaderStorageImageArrayNonUniformIndexing",),
    "InputAttachmentArrayNonUniformIndexing": ("v12.shaderInputAttachmentArrayNonUniformIndexing",),
    "UniformTexelBufferArrayNonUniformIndexing": ("v12.shaderUniformTexelBufferArrayNonUniformIndexing",),
    "StorageTexelBufferArrayNonUniformIndexing": ("v12.shaderStorageTexelBufferArrayNonUniformIndexing",),
    "VulkanMemoryModel": ("v12.vulkanMemoryModel",),
    "VulkanMemoryModelDeviceScope": ("v12.vulkanMemoryModelDeviceScope",),
    "PhysicalStorageBufferAddresses": ("v12.bufferDeviceAddress",),
    "ShaderLayer": ("v12.shaderOutputLayer",), "ShaderViewportIndex": ("v12.shaderOutputViewportIndex",),
    "DemoteToHelperInvocation": ("v13.shaderDemoteToHelperInvocation",),
    "RayTracingKHR": ("rtp.rayTracingPipeline", "as.accelerationStructure"),
    "RayTraversalPrimitiveCullingKHR": ("rtp.rayTraversalPrimitiveCulling",),
    "RayQueryKHR": ("rq.rayQuery", "as.accelerationStructure"),
    "RayTracingPositionFetchKHR": ("pos_fetch.rayTracingPositionFetch",),
    "MeshShadingEXT": ("mesh.meshShader",),
}
CAPABILITY_EXTENSIONS: dict[str, tuple[str, ...]] = {
    "RayTracingKHR": RT_EXTENSIONS, "RayQueryKHR": ("VK_KHR_ray_query", "VK_KHR_acceleration_structure",
                                                    "VK_KHR_deferred_host_operations"),
    "RayTracingPositionFetchKHR": ("VK_KHR_ray_tracing_position_fetch",),
    "MeshShadingEXT": ("VK_EXT_mesh_shader",),
    "FragmentShadingRateKHR": ("VK_KHR_fragment_shading_rate",),
    "FragmentBarycentricKHR": ("VK_KHR_fragment_shader_barycentric",),
}
# execution modes -> features (Vulkan spec, VUID-RuntimeSpirv-LocalSizeId-06434: LocalSizeId, which
# glslang emits for spec-constant workgroup sizes at SPIR-V 1.6, needs maintenance4; the hint is its sibling)
EXECUTION_MODE_NEEDS: dict[str, tuple[str, ...]] = {
    "LocalSizeId": ("v13.maintenance4",), "LocalSizeHintId": ("v13.maintenance4",),
}
# GroupNonUniform* capabilities -> subgroup operation bit names (checked against device properties)
SUBGROUP_OPS = {"GroupNonUniform": "basic", "GroupNonUniformVote": "vote",
                "GroupNonUniformArithmetic": "arithmetic", "GroupNonUniformBallot": "ballot",
                "GroupNonUniformShuffle": "shuffle", "GroupNonUniformShuffleRelative": "shuffle_relative",
                "GroupNonUniformClustered": "clustered", "GroupNonUniformQuad": "quad"}

UPDATE_AFTER_BIND = {
    "uniform_buffer": "v12.descriptorBindingUniformBufferUpdateAfterBind",
    "combined_image_sampler": "v12.descriptorBindingSampledImageUpdateAfterBind",
    "sampled_image": "v12.descriptorBindingSampledImageUpdateAfterBind",
    "sampler": "v12.descriptorBindingSampledImageUpdateAfterBind",
    "storage_image": "v12.descriptorBindingStorageImageUpdateAfterBind",
    "storage_buffer": "v12.descriptorBindingStorageBufferUpdateAfterBind",
    "uniform_texel_buffer": "v12.descriptorBindingUniformTexelBufferUpdateAfterBind",
    "storage_texel_buffer": "v12.descriptorBindingStorageTexelBufferUpdateAfterBind",
    "acceleration_structure": "as.descriptorBindingAccelerationStructureUpdateAfterBind",
}


@dataclasses.dataclass(frozen=True)
class Needs:
    features: frozenset[str] = frozenset()
    extensions: frozenset[str] = frozenset()
    subgroup_ops: frozenset[str] = frozenset()      # (stage, op) as "stage:op"
    sample_counts: frozenset[tuple[str, int]] = frozenset()  # ("color"|"depth"|"stencil", n)
    ray_recursion: frozenset[int] = frozenset()     # maxPipelineRayRecursionDepth values
    formats: frozenset[tuple[str, str]] = frozenset()  # ("color"|"depth_stencil", format) attachments
    limits: frozenset[tuple[str, int]] = frozenset()   # (device limit, the value it must reach)
    probes: frozenset[str] = frozenset()   # features or extensions a negated `requires` asks about, not enabled

    def __or__(self, other: "Needs") -> "Needs":
        return Needs(self.features | other.features, self.extensions | other.extensions,
                     self.subgroup_ops | other.subgroup_ops, self.sample_counts | other.sample_counts,
                     self.ray_recursion | other.ray_recursion, self.formats | other.formats,
                     self.limits | other.limits, self.probes | other.probes)

    def keys(self) -> set[str]:
        """Every requirement as one string, as the driver reports what it lacks."""
        return (set(self.features) | set(self.extensions) | {f"subgroup:{s}" for s in self.subgroup_ops}
                | {f"samples:{k}:{n}" for k, n in self.sample_counts}
                | {f"ray_recursion:{n}" for n in self.ray_recursion}
                | {f"format:{u}:{f}" for u, f in self.formats}
                | {f"limit:{name}:{n}" for name, n in self.limits} | set(self.probes))

    def to_json(self) -> dict[str, list[object]]:
        return {"features": sorted(self.features), "extensions": sorted(self.extensions),
                "subgroup_ops": sorted(self.subgroup_ops),
                "sample_counts": sorted([list(s) for s in self.sample_counts]),
                "ray_recursion": sorted(self.ray_recursion),
                "formats": sorted([list(f) for f in self.formats]),
                "limits": sorted([list(x) for x in self.limits])} | (
                    {"probes": sorted(self.probes)} if self.probes else {})


# (stage, what spirv.stage_limits reports) -> the device limit it must not exceed
# (VkPhysicalDeviceLimits, VkPhysicalDeviceMeshShaderPropertiesEXT); a [i] suffix is an array element
STAGE_LIMITS = {
    ("mesh", "output_vertices"): "maxMeshOutputVertices", ("mesh", "output_primitives"): "maxMeshOutputPrimitives",
    ("mesh", "workgroup"): "maxMeshWorkGroupInvocations", ("mesh", "size"): "maxMeshWorkGroupSize",
    ("task", "workgroup"): "maxTaskWorkGroupInvocations", ("task", "size"): "maxTaskWorkGroupSize",
    ("task", "task_payload"): "maxTaskPayloadSize",
    ("geometry", "output_vertices"): "maxGeometryOutputVertices",
    ("geometry", "invocations"): "maxGeometryShaderInvocations",
    ("tess_control", "output_vertices"): "maxTessellationPatchSize",
}


# what in a description or a shader asks for each limit
LIMIT_SOURCES = {
    "maxMeshOutputVertices": "the mesh shader's max_vertices",
    "maxMeshOutputPrimitives": "the mesh shader's max_primitives",
    "maxMeshWorkGroupInvocations": "the mesh shader's workgroup size",
    "maxMeshWorkGroupSize": "the mesh shader's local_size",
    "maxTaskWorkGroupInvocations": "the task shader's workgroup size",
    "maxTaskWorkGroupSize": "the task shader's local_size",
    "maxTaskPayloadSize": "the task shader's taskPayloadSharedEXT",
    "maxGeometryOutputVertices": "the geometry shader's max_vertices",
    "maxGeometryShaderInvocations": "the geometry shader's invocations",
    "maxTessellationPatchSize": "patch_control_points or the tess_control shader's vertices",
}


def stage_limit_needs(stage: str, limits: dict[str, int]) -> set[tuple[str, int]]:
    """(device limit, value) pairs a ``stage`` shader with ``limits``
    (spirv.stage_limits) needs."""
    out = set()
    for what, n in limits.items():
        name = STAGE_LIMITS.get((stage, what))
        if name is not None:
            out.add((name, n))
    dims = [limits.get(f"local_size_{c}") for c in "xyz"]
    if (stage, "size") in STAGE_LIMITS and all(d is not None for d in dims):
        out.add((STAGE_LIMITS[(stage, "workgroup")], dims[0] * dims[1] * dims[2]))   # type: ignore[operator]
        out.update((f"{STAGE_LIMITS[(stage, 'size')]}[{i}]", d) for i, d in enumerate(dims))   # type: ignore[misc]
    return out


def module_needs(capabilities: tuple[str, ...], execution_modes: tuple[str, ...]) -> tuple[set[str], set[str]]:
    """(features, extensions) a module needs for its capabilities and execution modes."""
    feats = {f for c in capabilities for f in CAPABILITY_NEEDS.get(c, ())}
    feats.update(f for m in execution_modes for f in EXECUTION_MODE_NEEDS.get(m, ()))
    exts = {e for c in capabilities for e in CAPABILITY_EXTENSIONS.get(c, ())}
    return feats, exts


def pipeline_needs(p: PipelineDesc, reflections: dict[str, Reflection], scalar: set[str]) -> Needs:
    """Features and extensions pipeline ``p`` needs. ``reflections`` and
    ``scalar`` are keyed by shader variant."""
    feats: set[str] = set()
    exts: set[str] = set()
    sub: set[str] = set()
    samples: set[tuple[str, int]] = set()
    recursion: set[int] = set()
    formats: set[tuple[str, str]] = set()
    limits: set[tuple[str, int]] = set()
    probes: set[str] = set()
    for key in p.requires:
        if key.startswith("!"):
            probes.add(key[1:])     # asked of the device, never enabled
        elif key.startswith("VK_"):
            exts.add(key)
        elif "." in key:
            feats.add(key)
    for s in p.shaders():
        r = reflections[s.variant]
        f, e = module_needs(r.capabilities, r.execution_modes)
        feats |= f
        exts |= e
        for cap in r.capabilities:
            if cap in SUBGROUP_OPS:
                sub.add(f"{enums.STAGE_OF_EXT[s.stage.value]}:{SUBGROUP_OPS[cap]}")
        if s.variant in scalar:
            feats.add("v12.scalarBlockLayout")
        limits |= stage_limit_needs(enums.STAGE_OF_EXT[s.stage.value], dict(r.limits))
    for layout in p.layouts:
        if layout.push_descriptor:
            exts.add("VK_KHR_push_descriptor")
        for b in layout.bindings:
            if b.type == "acceleration_structure":
                feats.add("as.accelerationStructure")
                exts.update(("VK_KHR_acceleration_structure", "VK_KHR_deferred_host_operations"))
            if "update_after_bind" in b.flags:
                feats.add(UPDATE_AFTER_BIND[b.type])   # its struct's extension is added below
            if "partially_bound" in b.flags:
                feats.add("v12.descriptorBindingPartiallyBound")
            if "variable_count" in b.flags:
                feats.add("v12.descriptorBindingVariableDescriptorCount")
            if "update_unused_while_pending" in b.flags:
                feats.add("v12.descriptorBindingUpdateUnusedWhilePending")
    if isinstance(p, GraphicsPipelineDesc):
        _graphics_needs(p, reflections, feats, exts, samples, formats, limits)
    if isinstance(p, RTPipelineDesc):
        feats.update(("rtp.rayTracingPipeline", "as.accelerationStructure", "v12.bufferDeviceAddress"))
        exts.update(RT_EXTENSIONS)
        recursion.add(p.max_recursion_depth)
    for f in list(feats):
        ext = FEATURE_STRUCTS.get(f.split(".", 1)[0], ("", "", None))[2]
        if ext:
            exts.add(ext)
    return Needs(frozenset(feats), frozenset(exts), frozenset(sub), frozenset(samples), frozenset(recursion),
                 frozenset(formats), frozenset(limits), frozenset(probes))


def _graphics_needs(p: GraphicsPipelineDesc, reflections: dict[str, Reflection], feats: set[str], exts: set[str],
                    samples: set[tuple[str, int]], formats: set[tuple[str, str]],
                    limits: set[tuple[str, int]]) -> None:
    """What a graphics pipeline's description needs, added to the sets."""
    feats.add("v13.dynamicRendering")
    # the stages' own features (their capabilities ask for them too)
    for ref, feat in ((p.task, "mesh.taskShader"), (p.mesh, "mesh.meshShader"),
                      (p.tess_control, "core.tessellationShader"), (p.geometry, "core.geometryShader")):
        if ref is not None:
            feats.add(feat)
    if p.patch_control_points:
        limits.add(("maxTessellationPatchSize", p.patch_control_points))
    if p.fragment is not None and any("input_attachment" in r.kinds
                                      for r in reflections[p.fragment.variant].resources):
        # input attachments under dynamic rendering: Vulkan 1.4 core (dynamic rendering local read)
        feats.add("v14.dynamicRenderingLocalRead")
    for d in p.dynamic_states:
        if d in enums.DYNAMIC_STATE_NEEDS:
            ext, feat = enums.DYNAMIC_STATE_NEEDS[d]
            exts.add(ext)
            feats.add(feat)
    formats.update(("color", f) for f in p.color_formats)
    formats.update(("depth_stencil", f) for f in (p.depth_format, p.stencil_format) if f != "undefined")
    if p.polygon_mode != "fill":
        feats.add("core.fillModeNonSolid")
    if p.samples > 1:
        if p.color_formats:
            samples.add(("color", p.samples))
        if p.depth_format != "undefined":
            samples.add(("depth", p.samples))
        if p.stencil_format != "undefined":
            samples.add(("stencil", p.samples))
    if p.depth_bias is not None and p.depth_bias.clamp != 0.0 and "depth_bias" not in p.dynamic_states:
        feats.add("core.depthBiasClamp")
    if any(b.enable and b.src_color.startswith("src1") for b in p.blend):
        feats.add("core.dualSrcBlend")


@functools.lru_cache(maxsize=1)
def requirement_names() -> dict[str, str]:
    """Names a pipeline or layout may list in ``requires`` -> feature key:
    every member of the feature structs above and of VkPhysicalDeviceFeatures,
    in snake case (``ray_tracing_pipeline`` -> ``rtp.rayTracingPipeline``)."""
    import vulkan

    ffi = vulkan.ffi
    out: dict[str, str] = {}
    structs = [("core", "VkPhysicalDeviceFeatures")] + [(k, v[0]) for k, v in FEATURE_STRUCTS.items()]
    for key, ctype in structs:
        if key == "v14":
            from .vulkan.vk14 import V14_FEATURES

            members = list(V14_FEATURES)
        else:
            members = [m for m, _ in ffi.typeof(ctype).fields if m not in ("sType", "pNext")]
        for member in members:
            out.setdefault(snake(member), f"{key}.{member}")
    return out


def snake(name: str) -> str:
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name).lower()


def requirement_key(name: str) -> str | None:
    """The requirement key for a ``requires`` entry: a feature name or a
    device extension (VK_...), negated by a leading ``!`` (the pipeline is
    for devices without it: ``!rtp.rayTracingPipeline``); None when unknown."""
    if name.startswith("!"):
        key = requirement_key(name[1:].lstrip())
        return None if key is None or key.startswith("!") else "!" + key
    if re.fullmatch(r"VK_[A-Z0-9]+_\w+", name):
        return name
    return requirement_names().get(snake(name))


def label(key: str) -> str:
    """A requirement key as a user reads it."""
    if key.startswith("VK_"):
        return f"extension {key}"
    if key.startswith("subgroup:"):
        _, stage, op = key.split(":")
        return f"subgroup {op} operations in {stage} shaders"
    if key.startswith("format:"):
        _, usage, fmt = key.split(":")
        return f"format {fmt} as a {usage.replace('_', '-')} attachment"
    if key.startswith("limit:"):
        _, name, n = key.split(":")
        return f"{name} >= {n}, which {LIMIT_SOURCES[name.split('[')[0]]} asks for"
    if key.startswith("ray_recursion:"):
        return f"ray recursion depth {key.split(':')[1]} (maxRayRecursionDepth)"
    if key.startswith("samples:"):
        _, kind, n = key.split(":")
        return f"{n}x multisampling of {kind} attachments"
    struct, member = key.split(".", 1)
    ctype = "VkPhysicalDeviceFeatures" if struct == "core" else FEATURE_STRUCTS[struct][0]
    return f"feature {member} ({ctype})"
