// train/mlp_tiled_common.glsl: what mlp_forward_tiled and mlp_backward_tiled share: a workgroup
// of 64 invocations takes a tile of MLP_TILE rows through the network layer by layer, the
// activations in shared memory; within a layer each invocation computes (row, output) pairs
// in turn (neighbouring invocations: neighbouring outputs of one row, which read the same
// input activations). No per-invocation arrays (what made the per-row passes slow on a CPU
// device: their activations lived in memory indexed at run time).
// The including pass declares `mlp_weights[]`, `MLP_INPUT(row, j)` and its push constants
// (pc.n) first.
#ifndef VKSPLAT_MLP_TILED_COMMON_GLSL
#define VKSPLAT_MLP_TILED_COMMON_GLSL

#define MLP_TILE 16u
#define MLP_WG 64u
layout(local_size_x = 64) in;

#include "lib/mlp.glsl"

shared float s_x[MLP_TILE][MLP_MAX_INPUT];
// The hidden layers' outputs (ReLU applied), layer l at s_a[l].
shared float s_a[MLP_MAX_LAYERS - 1u][MLP_TILE][MLP_MAX_WIDTH];

// Input j of layer l for tile row r.
float tile_layer_input(uint l, uint r, uint j) {
    return l == 0u ? s_x[r][j] : s_a[l - 1u][r][j];
}

// Loads the tile's input rows (zeros past pc.n) and runs the hidden layers into s_a; the last
// layer's output of (r, o) is then tile_output(r, o). Ends with a barrier.
void tile_forward(uint row0) {
    const uint lid = gl_LocalInvocationID.x;
    for (uint idx = lid; idx < MLP_TILE * MLP_D0; idx += MLP_WG) {
        const uint r = idx / MLP_D0, j = idx % MLP_D0;
        s_x[r][j] = row0 + r < pc.n ? MLP_INPUT(row0 + r, j) : 0.0;
    }
    barrier();
    for (uint l = 0u; l + 1u < MLP_LAYERS; ++l) {
        const uint din = mlp_dim(l), dout = mlp_dim(l + 1u), off = mlp_offset(l);
        for (uint idx = lid; idx < MLP_TILE * dout; idx += MLP_WG) {
            const uint r = idx / dout, o = idx % dout;
            float acc = mlp_weights[off + dout * din + o];
            for (uint j = 0u; j < din; ++j) acc += mlp_weights[off + o * din + j] * tile_layer_input(l, r, j);
            s_a[l][r][o] = max(acc, 0.0);
        }
        barrier();
    }
}

// The last layer's output o at tile row r (after tile_forward).
float tile_output(uint r, uint o) {
    const uint l = MLP_LAYERS - 1u;
    const uint din = mlp_dim(l), dout = mlp_dim(l + 1u), off = mlp_offset(l);
    float acc = mlp_weights[off + dout * din + o];
    for (uint j = 0u; j < din; ++j) acc += mlp_weights[off + o * din + j] * tile_layer_input(l, r, j);
    return acc;
}

#endif
