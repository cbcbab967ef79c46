#version 460
layout(lines) in;
layout(triangle_strip, max_vertices = 3) out;
layout(location = 0) in vec3 in_color[];
layout(location = 0) out vec3 color;
void main() {
    for (int i = 0; i < 2; ++i) { color = in_color[i]; gl_Position = gl_in[i].gl_Position; EmitVertex(); }
    EndPrimitive();
}
