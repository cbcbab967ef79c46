#version 460
// a tree written on Windows
#include "inc2\bar.h"
layout(local_size_x = 1) in;
layout(set = 0, binding = 0) buffer B { float v[]; } b;
void main() { b.v[0] = bar(); }
