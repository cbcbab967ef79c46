#version 460
#include "common/bindings.glsl"

layout(location = 0) out vec3 out_direction;

void main() {
    vec2 uv = vec2((gl_VertexIndex << 1) & 2, gl_VertexIndex & 2);
    vec4 clip = vec4(uv * 2.0 - 1.0, 0.0, 1.0);
    vec4 world = global_ubo.inv_view_proj * clip;
    out_direction = world.xyz / world.w - global_ubo.camera_pos.xyz;
    gl_Position = clip;  // depth 0 with reverse-Z: behind everything
}
