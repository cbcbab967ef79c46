#version 460
// Diffuse irradiance cubemap by uniform hemisphere sampling.
#include <common/constants.glsl>

layout(local_size_x = 8, local_size_y = 8, local_size_z = 1) in;
layout(set = 0, binding = 0) uniform samplerCube environment;
layout(set = 0, binding = 1, rgba16f) uniform writeonly imageCube irradiance;

void main() {
    uint size = uint(imageSize(irradiance).x);
    vec2 uv = (vec2(gl_GlobalInvocationID.xy) + 0.5) / float(size) * 2.0 - 1.0;
    vec3 n = normalize(vec3(uv, 1.0));
    vec3 up = vec3(0.0, 1.0, 0.0);
    vec3 right = normalize(cross(up, n));
    up = cross(n, right);
    vec3 sum = vec3(0.0);
    float count = 0.0;
    for (float phi = 0.0; phi < 2.0 * PI; phi += 0.1) {
        for (float theta = 0.0; theta < 0.5 * PI; theta += 0.1) {
            vec3 t = vec3(sin(theta) * cos(phi), sin(theta) * sin(phi), cos(theta));
            vec3 dir = t.x * right + t.y * up + t.z * n;
            sum += texture(environment, dir).rgb * cos(theta) * sin(theta);
            count += 1.0;
        }
    }
    imageStore(irradiance, ivec3(gl_GlobalInvocationID), vec4(PI * sum / count, 1.0));
}
