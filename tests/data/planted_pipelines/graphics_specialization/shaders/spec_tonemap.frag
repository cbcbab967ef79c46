#version 460
layout(constant_id = 0) const float EXPOSURE = 1.0;
layout(location = 0) in vec2 in_uv;
layout(location = 0) out vec4 out_color;
void main() { out_color = vec4(in_uv * EXPOSURE, 0.0, 1.0); }
