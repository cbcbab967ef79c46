#ifndef HIMALAYA_DEPTH_PREPASS_GLSL
#define HIMALAYA_DEPTH_PREPASS_GLSL
// Shared body of the depth prepass fragment shaders: writes view-space
// normals for GTAO; depth comes from the rasterizer. ALPHA_MASK=1 enables
// the alpha test (one source, two variants: see pipelines.toml).
#include "bindings.glsl"

layout(location = 0) in vec3 in_normal;
layout(location = 1) in vec2 in_uv;

layout(location = 0) out vec4 out_normal;

layout(push_constant) uniform PushConstants {
    mat4 model;
    uint material_index;
} pc;

void depth_prepass_main() {
#ifdef ALPHA_MASK
#if ALPHA_MASK
    Material m = material_buffer.materials[pc.material_index];
    float alpha = sample_bindless(m.base_color_tex, in_uv).a * m.base_color_factor.a;
    if (alpha < ALPHA_CUTOFF) {
        discard;
    }
#endif
#endif
    out_normal = vec4(normalize(in_normal) * 0.5 + 0.5, 1.0);
}

#endif // HIMALAYA_DEPTH_PREPASS_GLSL
