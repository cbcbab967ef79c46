#include "a.glsl"
#include "./a.glsl"
#include "sub/../a.glsl"
float x;
