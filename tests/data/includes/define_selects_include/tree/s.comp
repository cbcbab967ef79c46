#version 460
#ifdef USE_B
#include "b.glsl"
#else
#include "a.glsl"
#endif
layout(local_size_x = 1) in;
layout(set = 0, binding = 0) buffer B { float v[]; } b;
void main() { b.v[0] = f(); }
