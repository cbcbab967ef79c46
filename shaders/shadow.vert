#version 460
// Depth-only shadow map rendering for one cascade.
#include "common/bindings.glsl"

layout(location = 0) in vec3 in_position;
layout(location = 1) in vec2 in_uv;

layout(location = 0) out vec2 out_uv;

layout(push_constant) uniform PushConstants {
    mat4 model;
    uint material_index;
    uint light_index;
} pc;

void main() {
    out_uv = in_uv;
    gl_Position = light_buffer.lights[pc.light_index].view_proj * pc.model * vec4(in_position, 1.0);
}
