#version 460
// mlp_forward: a small MLP per row, the parameters read from their buffer (any size within
// lib/mlp.glsl's limits); see train/mlp_rows_forward.glsl.
#include "train/mlp_rows_forward.glsl"
