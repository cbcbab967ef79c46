#version 460
// Alpha-tested shadow casters; opaque casters use no fragment shader.
#include "common/bindings.glsl"

layout(location = 0) in vec2 in_uv;

layout(push_constant) uniform PushConstants {
    mat4 model;
    uint material_index;
    uint light_index;
} pc;

void main() {
    Material m = material_buffer.materials[pc.material_index];
    if (sample_bindless(m.base_color_tex, in_uv).a * m.base_color_factor.a < ALPHA_CUTOFF) {
        discard;
    }
}
