// shared by victim.frag and unbuilt.frag
#define TINT vec4(0.25, 0.5, 0.75, 1.0)
