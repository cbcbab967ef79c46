#version 460
#include "common/bindings.glsl"
#include <common/transforms.glsl>

layout(location = 0) in vec3 in_position;
layout(location = 1) in vec3 in_normal;
layout(location = 2) in vec4 in_tangent;
layout(location = 3) in vec2 in_uv;

layout(location = 0) out vec3 out_world_pos;
layout(location = 1) out vec3 out_normal;
layout(location = 2) out vec4 out_tangent;
layout(location = 3) out vec2 out_uv;

layout(push_constant) uniform PushConstants {
    mat4 model;
    uint material_index;
} pc;

void main() {
    vec4 world = pc.model * vec4(in_position, 1.0);
    mat3 nm = normal_matrix(pc.model);
    out_world_pos = world.xyz;
    out_normal = normalize(nm * in_normal);
    out_tangent = vec4(normalize(nm * in_tangent.xyz), in_tangent.w);
    out_uv = in_uv;
    gl_Position = global_ubo.view_proj * world;
}
