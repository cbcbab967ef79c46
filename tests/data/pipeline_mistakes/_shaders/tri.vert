#version 460
layout(location = 0) out vec3 color;
void main() { color = vec3(1.0); gl_Position = vec4(0.0, 0.0, 0.0, 1.0); }
