#ifndef A_GLSL
#define A_GLSL
#include "b.glsl"
float fa() { return fb(); }
#endif
