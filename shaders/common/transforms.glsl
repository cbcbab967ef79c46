#ifndef HIMALAYA_TRANSFORMS_GLSL
#define HIMALAYA_TRANSFORMS_GLSL

vec3 world_position_from_depth(vec2 uv, float depth, mat4 inv_view_proj) {
    vec4 clip = vec4(uv * 2.0 - 1.0, depth, 1.0);
    vec4 world = inv_view_proj * clip;
    return world.xyz / world.w;
}

mat3 normal_matrix(mat4 model) {
    return transpose(inverse(mat3(model)));
}

#endif // HIMALAYA_TRANSFORMS_GLSL
