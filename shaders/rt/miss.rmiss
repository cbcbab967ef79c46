#version 460
// Environment miss: the path escapes to the sky.
#include "common.glsl"

layout(location = 0) rayPayloadInEXT PathPayload payload;

void main() {
    vec3 env = texture(bindless_cubemaps[nonuniformEXT(pc.env_cubemap)], gl_WorldRayDirectionEXT).rgb;
    payload.radiance += payload.throughput * env * pc.env_intensity;
    payload.done = 1u;
}
