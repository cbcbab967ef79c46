#ifndef B_GLSL
#define B_GLSL
#include "a.glsl"
float fb() { return 1.0; }
#endif
