#version 460
// Prefilters an environment cubemap for split-sum specular IBL (one mip per dispatch).
#include <common/constants.glsl>
#include <common/brdf.glsl>
#include <common/noise.glsl>

layout(local_size_x = 8, local_size_y = 8, local_size_z = 1) in;
layout(set = 0, binding = 0) uniform samplerCube environment;
layout(set = 0, binding = 1, rgba16f) uniform writeonly imageCube prefiltered;

layout(push_constant) uniform PushConstants {
    float roughness;
    uint sample_count;
    uint mip_size;
} pc;

vec3 cube_direction(uvec3 id, uint size) {
    vec2 uv = (vec2(id.xy) + 0.5) / float(size) * 2.0 - 1.0;
    switch (id.z) {
        case 0u: return normalize(vec3(1.0, -uv.y, -uv.x));
        case 1u: return normalize(vec3(-1.0, -uv.y, uv.x));
        case 2u: return normalize(vec3(uv.x, 1.0, uv.y));
        case 3u: return normalize(vec3(uv.x, -1.0, -uv.y));
        case 4u: return normalize(vec3(uv.x, -uv.y, 1.0));
        default: return normalize(vec3(-uv.x, -uv.y, -1.0));
    }
}

vec3 importance_sample_ggx(vec2 xi, vec3 n, float roughness) {
    float a = roughness * roughness;
    float phi = 2.0 * PI * xi.x;
    float cos_theta = sqrt((1.0 - xi.y) / (1.0 + (a * a - 1.0) * xi.y));
    float sin_theta = sqrt(1.0 - cos_theta * cos_theta);
    vec3 h = vec3(cos(phi) * sin_theta, sin(phi) * sin_theta, cos_theta);
    vec3 up = abs(n.z) < 0.999 ? vec3(0.0, 0.0, 1.0) : vec3(1.0, 0.0, 0.0);
    vec3 t = normalize(cross(up, n));
    vec3 b = cross(n, t);
    return normalize(t * h.x + b * h.y + n * h.z);
}

void main() {
    if (any(greaterThanEqual(gl_GlobalInvocationID.xy, uvec2(pc.mip_size)))) {
        return;
    }
    vec3 n = cube_direction(gl_GlobalInvocationID, pc.mip_size);
    uint seed = gl_GlobalInvocationID.x * 1973u + gl_GlobalInvocationID.y * 9277u + gl_GlobalInvocationID.z * 26699u;
    vec3 sum = vec3(0.0);
    float weight = 0.0;
    for (uint i = 0u; i < pc.sample_count; ++i) {
        vec2 xi = vec2(random01(seed), random01(seed));
        vec3 h = importance_sample_ggx(xi, n, pc.roughness);
        vec3 l = normalize(2.0 * dot(n, h) * h - n);
        float n_dot_l = dot(n, l);
        if (n_dot_l > 0.0) {
            sum += textureLod(environment, l, 0.0).rgb * n_dot_l;
            weight += n_dot_l;
        }
    }
    imageStore(prefiltered, ivec3(gl_GlobalInvocationID), vec4(sum / max(weight, EPSILON), 1.0));
}
