#version 460
// mlp_forward_shared: a small MLP per row with the parameters copied into shared memory first
// (networks that fit the device's shared memory); see train/mlp_rows_forward.glsl.
#define MLP_SHARED_WEIGHTS
#include "train/mlp_rows_forward.glsl"
