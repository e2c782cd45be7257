#version 460
// blend_backward_cas: blend_backward without float atomics. Same bindings and maths (see
// blend_backward.comp and blend_backward_body.glsl); grad2d is updated with an
// atomicCompSwap retry loop on its bits (lock-free: a failed swap means another invocation's
// succeeded, nothing waits on a flag another invocation must set). With the specialisation
// constant DETERMINISTIC = 1 it uses no atomics at all: it writes isect_partials[M * 12], one
// row per intersection (the sum over the tile's pixels, in a fixed order), which
// backward_reduce sums per Gaussian; intersections past the tile's last contributor are not
// written (zero them first).
#include "backward/blend_backward_body.glsl"
