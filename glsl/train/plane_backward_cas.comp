#version 460
// plane_backward_cas: the feature planes' backward on any device: each add is a
// compare-and-swap loop on the float's bits (lock-free: a failed swap means another
// invocation's succeeded); see train/plane_backward_body.glsl.
#include "train/plane_backward_body.glsl"
