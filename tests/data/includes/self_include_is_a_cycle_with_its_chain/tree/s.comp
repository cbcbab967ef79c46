#version 460
#ifndef S_COMP
#define S_COMP
#include "s.comp"
#endif
layout(local_size_x = 1) in;
void main() {}
