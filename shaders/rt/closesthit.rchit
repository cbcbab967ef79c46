#version 460
#define HIMALAYA_RAY_TRACING
// Quoted include resolved from the include root: there is no rt/common/bindings.glsl.
#include "common/bindings.glsl"
#include "rt/common.glsl"
#include "common/brdf.glsl"
#include <common/noise.glsl>

layout(location = 0) rayPayloadInEXT PathPayload payload;
layout(location = 1) rayPayloadEXT uint shadow_visible;
hitAttributeEXT vec2 barycentrics;

vec3 cosine_sample_hemisphere(vec3 n, inout uint seed) {
    float r1 = random01(seed);
    float r2 = random01(seed);
    float phi = 2.0 * PI * r1;
    vec3 up = abs(n.z) < 0.999 ? vec3(0.0, 0.0, 1.0) : vec3(1.0, 0.0, 0.0);
    vec3 t = normalize(cross(up, n));
    vec3 b = cross(n, t);
    return normalize(t * cos(phi) * sqrt(r2) + b * sin(phi) * sqrt(r2) + n * sqrt(1.0 - r2));
}

void main() {
    GeometryInfo geo = geometry_infos.geometries[gl_InstanceCustomIndexEXT + gl_GeometryIndexEXT];
    IndexBuffer indices = IndexBuffer(geo.index_address);
    VertexBuffer vertices = VertexBuffer(geo.vertex_address);
    uint base = 3u * uint(gl_PrimitiveID);
    Vertex v0 = vertices.v[indices.i[base]];
    Vertex v1 = vertices.v[indices.i[base + 1u]];
    Vertex v2 = vertices.v[indices.i[base + 2u]];
    vec3 w = vec3(1.0 - barycentrics.x - barycentrics.y, barycentrics.x, barycentrics.y);
    vec3 n = normalize(mat3(gl_ObjectToWorldEXT) * (v0.normal * w.x + v1.normal * w.y + v2.normal * w.z));
    vec2 uv = v0.uv * w.x + v1.uv * w.y + v2.uv * w.z;
    Material m = material_buffer.materials[geo.material_index];
    vec3 albedo = sample_bindless(m.base_color_tex, uv).rgb * m.base_color_factor.rgb;
    vec3 hit = gl_WorldRayOriginEXT + gl_WorldRayDirectionEXT * gl_HitTEXT;

    DirectionalLight sun = light_buffer.lights[0];
    vec3 l = normalize(-sun.direction_intensity.xyz);
    shadow_visible = 0u;
    traceRayEXT(tlas, gl_RayFlagsTerminateOnFirstHitEXT | gl_RayFlagsSkipClosestHitShaderEXT, 0xFF,
                0, 0, 1, hit + n * EPSILON, EPSILON, l, 1e30, 1);
    if (shadow_visible != 0u) {
        payload.radiance += payload.throughput * brdf_cook_torrance(n, -gl_WorldRayDirectionEXT, l, albedo,
                            m.metallic_factor, max(m.roughness_factor, 0.045))
                          * sun.color.rgb * sun.direction_intensity.w;
    }
    payload.throughput *= albedo;
    payload.next_origin = hit + n * EPSILON;
    payload.next_direction = cosine_sample_hemisphere(n, payload.seed);
}
