"""Names used in pipelines.toml and the Vulkan values behind them.

Names are the Vulkan enumerant without its prefix, in lower case
(``r16g16b16a16_sfloat``, ``triangle_list``, ``depth_bias``). Values are
read from ``vulkan.lib`` (cffi's parsed header): the PyPI package's
module-level constants are wrong in places (see the notes).
"""
from __future__ import annotations

import functools
from typing import Any

DESCRIPTOR_TYPES = {
    "sampler": "VK_DESCRIPTOR_TYPE_SAMPLER",
    "combined_image_sampler": "VK_DESCRIPTOR_TYPE_COMBINED_IMAGE_SAMPLER",
    "sampled_image": "VK_DESCRIPTOR_TYPE_SAMPLED_IMAGE",
    "storage_image": "VK_DESCRIPTOR_TYPE_STORAGE_IMAGE",
    "uniform_texel_buffer": "VK_DESCRIPTOR_TYPE_UNIFORM_TEXEL_BUFFER",
    "storage_texel_buffer": "VK_DESCRIPTOR_TYPE_STORAGE_TEXEL_BUFFER",
    "uniform_buffer": "VK_DESCRIPTOR_TYPE_UNIFORM_BUFFER",
    "storage_buffer": "VK_DESCRIPTOR_TYPE_STORAGE_BUFFER",
    "uniform_buffer_dynamic": "VK_DESCRIPTOR_TYPE_UNIFORM_BUFFER_DYNAMIC",
    "storage_buffer_dynamic": "VK_DESCRIPTOR_TYPE_STORAGE_BUFFER_DYNAMIC",
    "input_attachment": "VK_DESCRIPTOR_TYPE_INPUT_ATTACHMENT",
    "acceleration_structure": "VK_DESCRIPTOR_TYPE_ACCELERATION_STRUCTURE_KHR",
}

STAGES = {
    "vertex": "VK_SHADER_STAGE_VERTEX_BIT",
    "tess_control": "VK_SHADER_STAGE_TESSELLATION_CONTROL_BIT",
    "tess_evaluation": "VK_SHADER_STAGE_TESSELLATION_EVALUATION_BIT",
    "geometry": "VK_SHADER_STAGE_GEOMETRY_BIT",
    "fragment": "VK_SHADER_STAGE_FRAGMENT_BIT",
    "compute": "VK_SHADER_STAGE_COMPUTE_BIT",
    "raygen": "VK_SHADER_STAGE_RAYGEN_BIT_KHR",
    "any_hit": "VK_SHADER_STAGE_ANY_HIT_BIT_KHR",
    "closest_hit": "VK_SHADER_STAGE_CLOSEST_HIT_BIT_KHR",
    "miss": "VK_SHADER_STAGE_MISS_BIT_KHR",
    "intersection": "VK_SHADER_STAGE_INTERSECTION_BIT_KHR",
    "callable": "VK_SHADER_STAGE_CALLABLE_BIT_KHR",
    "task": "VK_SHADER_STAGE_TASK_BIT_EXT",
    "mesh": "VK_SHADER_STAGE_MESH_BIT_EXT",
    "all_graphics": "VK_SHADER_STAGE_ALL_GRAPHICS",
    "all_ray_tracing": None,   # every ray tracing stage
    "all": "VK_SHADER_STAGE_ALL",
}
RT_STAGES = ("raygen", "any_hit", "closest_hit", "miss", "intersection", "callable")
GRAPHICS_STAGES = ("vertex", "tess_control", "tess_evaluation", "geometry", "fragment")

# ShaderStage value (file extension) -> stage name above
STAGE_OF_EXT = {"vert": "vertex", "tesc": "tess_control", "tese": "tess_evaluation", "geom": "geometry",
                "frag": "fragment", "comp": "compute", "rgen": "raygen", "rahit": "any_hit",
                "rchit": "closest_hit", "rmiss": "miss", "rint": "intersection", "rcall": "callable",
                "task": "task", "mesh": "mesh"}

BINDING_FLAGS = {
    "update_after_bind": "VK_DESCRIPTOR_BINDING_UPDATE_AFTER_BIND_BIT",
    "partially_bound": "VK_DESCRIPTOR_BINDING_PARTIALLY_BOUND_BIT",
    "variable_count": "VK_DESCRIPTOR_BINDING_VARIABLE_DESCRIPTOR_COUNT_BIT",
    "update_unused_while_pending": "VK_DESCRIPTOR_BINDING_UPDATE_UNUSED_WHILE_PENDING_BIT",
}

TOPOLOGIES = ("point_list", "line_list", "line_strip", "triangle_list", "triangle_strip", "triangle_fan",
              "line_list_with_adjacency", "line_strip_with_adjacency", "triangle_list_with_adjacency",
              "triangle_strip_with_adjacency", "patch_list")
# the formats with a depth or a stencil aspect (x8_d24_unorm_pack32 is depth, though it starts with x)
DEPTH_FORMATS = ("d16_unorm", "x8_d24_unorm_pack32", "d32_sfloat", "d16_unorm_s8_uint", "d24_unorm_s8_uint",
                 "d32_sfloat_s8_uint")
STENCIL_FORMATS = ("s8_uint", "d16_unorm_s8_uint", "d24_unorm_s8_uint", "d32_sfloat_s8_uint")
INPUT_RATES = ("vertex", "instance")
CULL_MODES = ("none", "front", "back", "front_and_back")
FRONT_FACES = ("counter_clockwise", "clockwise")
POLYGON_MODES = ("fill", "line", "point")
COMPARE_OPS = ("never", "less", "equal", "less_or_equal", "greater", "not_equal", "greater_or_equal", "always")
BLEND_FACTORS = ("zero", "one", "src_color", "one_minus_src_color", "dst_color", "one_minus_dst_color",
                 "src_alpha", "one_minus_src_alpha", "dst_alpha", "one_minus_dst_alpha", "constant_color",
                 "one_minus_constant_color", "constant_alpha", "one_minus_constant_alpha",
                 "src_alpha_saturate")
BLEND_OPS = ("add", "subtract", "reverse_subtract", "min", "max")

DEFAULT_DYNAMIC_STATES = ("viewport", "scissor", "cull_mode", "front_face", "depth_test_enable",
                          "depth_write_enable", "depth_compare_op", "depth_bias")

# Dynamic states beyond Vulkan 1.3 core: state -> (extension, feature)
DYNAMIC_STATE_NEEDS = {
    "logic_op": ("VK_EXT_extended_dynamic_state2", "eds2.extendedDynamicState2LogicOp"),
    "patch_control_points": ("VK_EXT_extended_dynamic_state2", "eds2.extendedDynamicState2PatchControlPoints"),
    "vertex_input": ("VK_EXT_vertex_input_dynamic_state", "vertex_input.vertexInputDynamicState"),
}
EDS3_STATES = ("tessellation_domain_origin", "depth_clamp_enable", "polygon_mode", "rasterization_samples",
               "sample_mask", "alpha_to_coverage_enable", "alpha_to_one_enable", "logic_op_enable",
               "color_blend_enable", "color_blend_equation", "color_write_mask", "rasterization_stream",
               "conservative_rasterization_mode", "extra_primitive_overestimation_size", "depth_clip_enable",
               "sample_locations_enable", "color_blend_advanced", "provoking_vertex_mode",
               "line_rasterization_mode", "line_stipple_enable", "depth_clip_negative_one_to_one")
for _s in EDS3_STATES:
    DYNAMIC_STATE_NEEDS[_s] = ("VK_EXT_extended_dynamic_state3",
                               "eds3.extendedDynamicState3" + "".join(w.title() for w in _s.split("_")))
CORE_DYNAMIC_STATES = ("viewport", "scissor", "line_width", "depth_bias", "blend_constants", "depth_bounds",
                       "stencil_compare_mask", "stencil_write_mask", "stencil_reference", "cull_mode",
                       "front_face", "primitive_topology", "viewport_with_count", "scissor_with_count",
                       "vertex_input_binding_stride", "depth_test_enable", "depth_write_enable",
                       "depth_compare_op", "depth_bounds_test_enable", "stencil_test_enable", "stencil_op",
                       "rasterizer_discard_enable", "depth_bias_enable", "primitive_restart_enable")
DYNAMIC_STATES = CORE_DYNAMIC_STATES + tuple(DYNAMIC_STATE_NEEDS)


@functools.lru_cache(maxsize=1)
def _lib() -> Any:
    import vulkan

    return vulkan.lib


@functools.lru_cache(maxsize=1)
def format_names() -> tuple[str, ...]:
    return tuple(n[len("VK_FORMAT_"):].lower() for n in dir(_lib()) if n.startswith("VK_FORMAT_")
                 and not n.endswith("_MAX_ENUM"))


def value(prefix: str, name: str) -> int:
    """The Vulkan value of ``name`` under ``prefix`` (VK_FORMAT_, ...),
    trying the core name, then _KHR and _EXT."""
    lib = _lib()
    base = prefix + name.upper()
    for cand in (base, base + "_BIT", base + "_KHR", base + "_EXT"):
        v = getattr(lib, cand, None)
        if isinstance(v, int):
            return v
    raise KeyError(name)


def stage_bits(names: tuple[str, ...]) -> int:
    lib = _lib()
    bits = 0
    for n in names:
        if n == "all_ray_tracing":
            bits |= stage_bits(RT_STAGES)
        else:
            bits |= getattr(lib, STAGES[n])
    return bits


def const(name: str) -> int:
    return int(getattr(_lib(), name))
