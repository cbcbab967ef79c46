#ifndef HIMALAYA_NORMAL_MAPPING_GLSL
#define HIMALAYA_NORMAL_MAPPING_GLSL
#include "transforms.glsl"

vec3 perturb_normal(vec3 n, vec4 tangent, vec3 sampled) {
    vec3 t = normalize(tangent.xyz - n * dot(n, tangent.xyz));
    vec3 b = cross(n, t) * tangent.w;
    vec3 ts = sampled * 2.0 - 1.0;
    return normalize(mat3(t, b, n) * ts);
}

#endif // HIMALAYA_NORMAL_MAPPING_GLSL
