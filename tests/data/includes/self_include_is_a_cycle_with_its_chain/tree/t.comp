#version 460
#include "h.glsl"
layout(local_size_x = 1) in;
void main() {}
