#version 460
// Depth prepass, alpha-tested (masked) geometry.
#define ALPHA_MASK 1
#include "common/depth_prepass.glsl"

void main() {
    depth_prepass_main();
}
