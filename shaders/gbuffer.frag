#version 460
// G-buffer bake: albedo, world normal and material parameters for the
// deferred lighting and the ray-traced reference. Two attachments share
// one format (r16g16b16a16_sfloat).
#include "common/bindings.glsl"
#include "common/normal_mapping.glsl"

layout(location = 0) in vec3 in_world_pos;
layout(location = 1) in vec3 in_normal;
layout(location = 2) in vec4 in_tangent;
layout(location = 3) in vec2 in_uv;

layout(location = 0) out vec4 out_albedo;     // r8g8b8a8_srgb
layout(location = 1) out vec4 out_normal;     // r16g16b16a16_sfloat
layout(location = 2) out vec4 out_material;   // r16g16b16a16_sfloat: metallic, roughness, emissive luminance

layout(push_constant) uniform PushConstants {
    layout(offset = 64) uint material_index;   // bytes 0..64 (the model matrix) belong to the vertex stage
} pc;

void main() {
    Material m = material_buffer.materials[pc.material_index];
    vec4 base = sample_bindless(m.base_color_tex, in_uv) * m.base_color_factor;
    vec3 n = perturb_normal(normalize(in_normal), in_tangent, sample_bindless(m.normal_tex, in_uv).xyz);
    vec2 mr = sample_bindless(m.metallic_roughness_tex, in_uv).bg;
    vec3 emissive = sample_bindless(m.emissive_tex, in_uv).rgb;
    out_albedo = base;
    out_normal = vec4(n, 0.0);
    out_material = vec4(mr.x * m.metallic_factor, clamp(mr.y * m.roughness_factor, 0.045, 1.0),
                        dot(emissive, vec3(0.2126, 0.7152, 0.0722)), 1.0);
}
