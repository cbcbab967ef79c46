#version 450
#include "common.glsl"
layout(location = 0) out vec4 o;
void main() { o = TINT * 0.5; }
