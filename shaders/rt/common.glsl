#ifndef HIMALAYA_RT_COMMON_GLSL
#define HIMALAYA_RT_COMMON_GLSL
// Path-tracing reference view: payloads and the per-geometry table.
#define HIMALAYA_RAY_TRACING
#extension GL_EXT_buffer_reference : require
#extension GL_EXT_scalar_block_layout : require
#extension GL_EXT_shader_explicit_arithmetic_types_int64 : require
#include "common/bindings.glsl"

struct PathPayload {
    vec3 radiance;
    vec3 throughput;
    vec3 next_origin;
    vec3 next_direction;
    uint seed;
    uint done;
};

struct Vertex {
    vec3 position;
    vec3 normal;
    vec2 uv;
};

layout(buffer_reference, scalar) readonly buffer VertexBuffer { Vertex v[]; };
layout(buffer_reference, scalar) readonly buffer IndexBuffer { uint i[]; };

struct GeometryInfo {
    uint64_t vertex_address;
    uint64_t index_address;
    uint material_index;
    uint pad;
};

layout(set = 0, binding = 4, scalar) readonly buffer GeometryInfos {
    GeometryInfo geometries[];
} geometry_infos;

layout(push_constant) uniform PushConstants {
    uint sample_count;
    uint max_bounces;
    uint env_cubemap;
    float env_intensity;
} pc;

#endif // HIMALAYA_RT_COMMON_GLSL
