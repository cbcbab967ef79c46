#version 460
#include "common/bindings.glsl"
#include "common/brdf.glsl"
#include "common/normal_mapping.glsl"

layout(location = 0) in vec3 in_world_pos;
layout(location = 1) in vec3 in_normal;
layout(location = 2) in vec4 in_tangent;
layout(location = 3) in vec2 in_uv;

layout(location = 0) out vec4 out_color;

layout(push_constant) uniform PushConstants {
    mat4 model;
    uint material_index;
} pc;

void main() {
    Material m = material_buffer.materials[pc.material_index];
    vec4 base = sample_bindless(m.base_color_tex, in_uv) * m.base_color_factor;
    vec3 n = perturb_normal(normalize(in_normal), in_tangent, sample_bindless(m.normal_tex, in_uv).xyz);
    vec2 mr = sample_bindless(m.metallic_roughness_tex, in_uv).bg;
    float metallic = mr.x * m.metallic_factor;
    float roughness = clamp(mr.y * m.roughness_factor, 0.045, 1.0);
    vec3 v = normalize(global_ubo.camera_pos.xyz - in_world_pos);
    vec3 color = vec3(0.0);
    uint count = min(global_ubo.light_count, MAX_DIRECTIONAL_LIGHTS);
    for (uint i = 0u; i < count; ++i) {
        DirectionalLight light = light_buffer.lights[i];
        vec3 l = normalize(-light.direction_intensity.xyz);
        color += brdf_cook_torrance(n, v, l, base.rgb, metallic, roughness)
               * light.color.rgb * light.direction_intensity.w;
    }
    color += sample_bindless(m.emissive_tex, in_uv).rgb;
    out_color = vec4(color, base.a);
}
