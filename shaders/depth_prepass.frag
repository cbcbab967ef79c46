#version 460
// Depth prepass, opaque geometry.
#include "common/depth_prepass.glsl"

void main() {
    depth_prepass_main();
}
