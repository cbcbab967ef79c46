#version 460
// Ground-truth ambient occlusion (horizon search) from depth and normals.
#define HIMALAYA_RENDER_TARGETS
#include "common/bindings.glsl"
#include "common/transforms.glsl"
#include "common/noise.glsl"

layout(local_size_x = 8, local_size_y = 8) in;
layout(set = 2, binding = 4, r8) uniform writeonly image2D ao_output;

layout(constant_id = 0) const int SLICE_COUNT = 2;
layout(constant_id = 1) const int STEPS_PER_SLICE = 4;

layout(push_constant) uniform PushConstants {
    float radius;
    float falloff;
    float intensity;
} pc;

void main() {
    ivec2 pixel = ivec2(gl_GlobalInvocationID.xy);
    vec2 uv = (vec2(pixel) + 0.5) * global_ubo.screen_size.zw;
    float depth = texture(rt_depth, uv).r;
    vec3 pos = world_position_from_depth(uv, depth, global_ubo.inv_view_proj);
    vec3 n = normalize(texture(rt_normal, uv).xyz * 2.0 - 1.0);
    float jitter = interleaved_gradient_noise(vec2(pixel));
    float visibility = 0.0;
    for (int s = 0; s < SLICE_COUNT; ++s) {
        float phi = (float(s) + jitter) * PI / float(SLICE_COUNT);
        vec2 dir = vec2(cos(phi), sin(phi));
        float horizon = -1.0;
        for (int k = 1; k <= STEPS_PER_SLICE; ++k) {
            vec2 suv = uv + dir * pc.radius * float(k) / float(STEPS_PER_SLICE) * global_ubo.screen_size.zw * 64.0;
            vec3 spos = world_position_from_depth(suv, texture(rt_depth, suv).r, global_ubo.inv_view_proj);
            vec3 delta = spos - pos;
            float len = length(delta);
            float falloff = clamp(1.0 - len / max(pc.falloff, EPSILON), 0.0, 1.0);
            horizon = max(horizon, dot(delta / max(len, EPSILON), n) * falloff);
        }
        visibility += 1.0 - max(horizon, 0.0);
    }
    imageStore(ao_output, pixel, vec4(pow(visibility / float(SLICE_COUNT), pc.intensity)));
}
