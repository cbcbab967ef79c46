#version 460
#include "common/bindings.glsl"

layout(location = 0) in vec3 in_position;
layout(location = 1) in vec3 in_normal;
layout(location = 2) in vec4 in_tangent;
layout(location = 3) in vec2 in_uv;

layout(location = 0) out vec3 out_normal;
layout(location = 1) out vec2 out_uv;

layout(push_constant) uniform PushConstants {
    mat4 model;
    uint material_index;
} pc;

void main() {
    out_normal = normalize(mat3(global_ubo.view) * mat3(pc.model) * in_normal);
    out_uv = in_uv;
    gl_Position = global_ubo.view_proj * pc.model * vec4(in_position, 1.0);
}
