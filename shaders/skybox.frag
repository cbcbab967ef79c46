#version 460
#include "common/bindings.glsl"

layout(location = 0) in vec3 in_direction;
layout(location = 0) out vec4 out_color;

layout(push_constant) uniform PushConstants {
    uint cubemap_index;
    float intensity;
} pc;

void main() {
    vec3 color = texture(bindless_cubemaps[nonuniformEXT(pc.cubemap_index)], normalize(in_direction)).rgb;
    out_color = vec4(color * pc.intensity, 1.0);
}
