#version 460
// blend_2dgs_backward_cas: blend_2dgs_backward without float atomics. Same bindings and maths
// (see blend_2dgs_backward.comp and blend_backward_body.glsl); grad2d is updated with an
// atomicCompSwap retry loop on its bits (lock-free). With the specialisation constant
// DETERMINISTIC = 1 it uses no atomics at all: it writes isect_partials[M * 20] (binding 13,
// as the 3DGS pass), one row per intersection (the sum over the tile's pixels, in a fixed
// order), which backward_reduce (KG = 20) sums per surfel; intersections past the tile's last
// contributor are not written (zero them first).
#define SURFEL 1
#include "backward/blend_backward_body.glsl"
