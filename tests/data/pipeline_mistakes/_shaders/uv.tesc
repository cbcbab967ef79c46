#version 460
layout(vertices = 3) out;
layout(location = 0) in vec3 in_color[];
layout(location = 1) in vec2 in_uv[];
layout(location = 0) out vec3 out_color[];
void main() {
    out_color[gl_InvocationID] = in_color[gl_InvocationID] * in_uv[gl_InvocationID].x;
    gl_out[gl_InvocationID].gl_Position = gl_in[gl_InvocationID].gl_Position;
    gl_TessLevelInner[0] = 1.0;
    gl_TessLevelOuter[0] = gl_TessLevelOuter[1] = gl_TessLevelOuter[2] = 1.0;
}
