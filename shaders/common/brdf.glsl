#ifndef HIMALAYA_BRDF_GLSL
#define HIMALAYA_BRDF_GLSL
#include <common/constants.glsl>

float d_ggx(float n_dot_h, float roughness) {
    float a = roughness * roughness;
    float a2 = a * a;
    float d = n_dot_h * n_dot_h * (a2 - 1.0) + 1.0;
    return a2 / max(PI * d * d, EPSILON);
}

float v_smith_ggx_correlated(float n_dot_v, float n_dot_l, float roughness) {
    float a2 = roughness * roughness * roughness * roughness;
    float gv = n_dot_l * sqrt(n_dot_v * n_dot_v * (1.0 - a2) + a2);
    float gl = n_dot_v * sqrt(n_dot_l * n_dot_l * (1.0 - a2) + a2);
    return 0.5 / max(gv + gl, EPSILON);
}

vec3 f_schlick(vec3 f0, float v_dot_h) {
    return f0 + (1.0 - f0) * pow(1.0 - v_dot_h, 5.0);
}

vec3 brdf_cook_torrance(vec3 n, vec3 v, vec3 l, vec3 albedo, float metallic, float roughness) {
    vec3 h = normalize(v + l);
    float n_dot_l = max(dot(n, l), 0.0);
    float n_dot_v = max(dot(n, v), EPSILON);
    float n_dot_h = max(dot(n, h), 0.0);
    vec3 f0 = mix(vec3(0.04), albedo, metallic);
    vec3 f = f_schlick(f0, max(dot(v, h), 0.0));
    vec3 spec = d_ggx(n_dot_h, roughness) * v_smith_ggx_correlated(n_dot_v, n_dot_l, roughness) * f;
    vec3 diffuse = (1.0 - f) * (1.0 - metallic) * albedo * INV_PI;
    return (diffuse + spec) * n_dot_l;
}

#endif // HIMALAYA_BRDF_GLSL
