#ifndef HIMALAYA_BINDINGS_GLSL
#define HIMALAYA_BINDINGS_GLSL
// Himalaya's three-set descriptor model:
//   set 0  global: per-frame UBO, light and material SSBOs (+ TLAS for ray tracing)
//   set 1  bindless: texture and cubemap arrays, non-uniform indexing
//   set 2  render targets: intermediates read by later passes

#extension GL_EXT_nonuniform_qualifier : require
#include "constants.glsl"

struct DirectionalLight {
    vec4 direction_intensity;  // xyz direction, w intensity
    vec4 color;
    mat4 view_proj;
};

struct Material {
    vec4 base_color_factor;
    float metallic_factor;
    float roughness_factor;
    uint base_color_tex;
    uint normal_tex;
    uint metallic_roughness_tex;
    uint emissive_tex;
    uint alpha_mode;  // 0 opaque, 1 mask
    uint pad;
};

layout(set = 0, binding = 0) uniform GlobalUBO {
    mat4 view;
    mat4 proj;
    mat4 view_proj;
    mat4 inv_view_proj;
    vec4 camera_pos;
    vec4 screen_size;  // xy size, zw 1/size
    uint light_count;
    uint frame_index;
    float time;
    float exposure;
} global_ubo;

layout(set = 0, binding = 1, std430) readonly buffer LightBuffer {
    DirectionalLight lights[];
} light_buffer;

layout(set = 0, binding = 2, std430) readonly buffer MaterialBuffer {
    Material materials[];
} material_buffer;

#ifdef HIMALAYA_RAY_TRACING
#extension GL_EXT_ray_tracing : require
layout(set = 0, binding = 3) uniform accelerationStructureEXT tlas;
#endif

layout(set = 1, binding = 0) uniform sampler2D bindless_textures[];
layout(set = 1, binding = 1) uniform samplerCube bindless_cubemaps[];

#ifdef HIMALAYA_RENDER_TARGETS
layout(set = 2, binding = 0) uniform sampler2D rt_depth;
layout(set = 2, binding = 1) uniform sampler2D rt_normal;
layout(set = 2, binding = 2) uniform sampler2D rt_hdr_color;
layout(set = 2, binding = 3) uniform sampler2D rt_ao;
#endif

vec4 sample_bindless(uint index, vec2 uv) {
    return texture(bindless_textures[nonuniformEXT(index)], uv);
}

#endif // HIMALAYA_BINDINGS_GLSL
