#version 460
#include "bad.glsl"
layout(local_size_x = 1) in;
layout(set = 0, binding = 0) buffer B { float v[]; } b;
void main() { b.v[0] = f(); }
