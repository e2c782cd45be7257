#version 460
// mlp_forward_tiled: mlp_forward's network and semantics (train/mlp_rows_forward.glsl) in the
// row-tile shape of train/mlp_tiled_common.glsl: one workgroup per MLP_TILE rows.
// Reads  inputs [row * in_stride + in_offset + j], mlp_weights.
// Writes outputs [row * out_stride + out_offset + k] (the rows' other floats are left alone).
#include "lib/common.glsl"

layout(std430, set = 0, binding = 0) readonly buffer Inputs { float inputs[]; };
layout(std430, set = 0, binding = 1) readonly buffer MlpWeights { float mlp_weights[]; };
layout(std430, set = 0, binding = 2) buffer Outputs { float outputs[]; };
layout(push_constant) uniform Push {
    uint n;
    uint in_stride;
    uint in_offset;
    uint out_stride;
    uint out_offset;
} pc;

#define MLP_INPUT(row, j) inputs[(row) * pc.in_stride + pc.in_offset + (j)]
#include "train/mlp_tiled_common.glsl"

void main() {
    const uint row0 = flat_workgroup_id() * MLP_TILE;
    tile_forward(row0);
    const uint dout = mlp_dim(MLP_LAYERS);
    for (uint idx = gl_LocalInvocationID.x; idx < MLP_TILE * dout; idx += MLP_WG) {
        const uint r = idx / dout, o = idx % dout;
        if (row0 + r < pc.n) outputs[(row0 + r) * pc.out_stride + pc.out_offset + o] = tile_output(r, o);
    }
}
