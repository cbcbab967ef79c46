#version 460
#define HIMALAYA_RENDER_TARGETS
#include "common/bindings.glsl"

layout(location = 0) in vec2 in_uv;
layout(location = 0) out vec4 out_color;

// ACES fitted curve (Stephen Hill).
vec3 aces_fitted(vec3 color) {
    const mat3 input_m = mat3(0.59719, 0.07600, 0.02840, 0.35458, 0.90834, 0.13383, 0.04823, 0.01566, 0.83777);
    const mat3 output_m = mat3(1.60475, -0.10208, -0.00327, -0.53108, 1.10813, -0.07276, -0.07367, -0.00605, 1.07602);
    color = input_m * color;
    vec3 a = color * (color + 0.0245786) - 0.000090537;
    vec3 b = color * (0.983729 * color + 0.4329510) + 0.238081;
    return clamp(output_m * (a / b), 0.0, 1.0);
}

void main() {
    vec3 hdr = texture(rt_hdr_color, in_uv).rgb * global_ubo.exposure;
    out_color = vec4(aces_fitted(hdr), 1.0);
}
