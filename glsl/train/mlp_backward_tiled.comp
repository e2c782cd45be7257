#version 460
// mlp_backward_tiled: mlp_backward's gradients (the parameter gradient per workgroup into
// partial rows, mlp_grad_reduce adding them in order; each row's input gradient when asked) in
// the row-tile shape of train/mlp_tiled_common.glsl: workgroup g takes the tile chunk_base + g of
// MLP_TILE rows, runs the hidden layers into shared memory, then per layer, back to front, sums
// the layer's parameter gradients over the tile's rows (each invocation its share of the
// parameters) and forms the deltas of the layer below (each invocation its share of the
// (row, input) pairs). Fixed loops, no atomics: the same bits run to run.
// Reads  inputs, mlp_weights, grad_outputs [row * gout_stride + gout_offset + k].
// Writes partials[group * params + p]; grad_inputs [row * gin_stride + gin_offset + j]
//        (overwritten) when pc.input_grads.
#include "lib/common.glsl"

layout(std430, set = 0, binding = 0) readonly buffer Inputs { float inputs[]; };
layout(std430, set = 0, binding = 1) readonly buffer MlpWeights { float mlp_weights[]; };
layout(std430, set = 0, binding = 2) readonly buffer GradOutputs { float grad_outputs[]; };
layout(std430, set = 0, binding = 3) writeonly buffer GradInputs { float grad_inputs[]; };
layout(std430, set = 0, binding = 4) writeonly buffer Partials { float partials[]; };
layout(push_constant) uniform Push {
    uint n;
    uint in_stride;
    uint in_offset;
    uint gout_stride;
    uint gout_offset;
    uint gin_stride;
    uint gin_offset;
    uint chunk_base;
    uint input_grads;
} pc;

#define MLP_INPUT(row, j) inputs[(row) * pc.in_stride + pc.in_offset + (j)]
#include "train/mlp_tiled_common.glsl"

// The deltas of the layer being differentiated (l & 1) and of the one below.
shared float s_d[2][MLP_TILE][MLP_MAX_WIDTH];

void main() {
    const uint lid = gl_LocalInvocationID.x;
    const uint group = flat_workgroup_id();
    const uint row0 = (pc.chunk_base + group) * MLP_TILE;
    const uint partial_row = group * mlp_params();
    tile_forward(row0);
    {
        const uint l = MLP_LAYERS - 1u;
        const uint dout = mlp_dim(MLP_LAYERS);
        for (uint idx = lid; idx < MLP_TILE * dout; idx += MLP_WG) {
            const uint r = idx / dout, o = idx % dout;
            s_d[l & 1u][r][o] = row0 + r < pc.n ? grad_outputs[(row0 + r) * pc.gout_stride + pc.gout_offset + o] : 0.0;
        }
    }
    barrier();
    for (uint ll = MLP_LAYERS; ll > 0u; --ll) {
        const uint l = ll - 1u;
        const uint din = mlp_dim(l), dout = mlp_dim(l + 1u), off = mlp_offset(l);
        const uint cur = l & 1u, below = cur ^ 1u;
        // dW[o][j] = Σ_r δ[r][o] a[r][j], db[o] = Σ_r δ[r][o].
        for (uint p = lid; p < dout * (din + 1u); p += MLP_WG) {
            const bool weight = p < dout * din;
            const uint o = weight ? p / din : p - dout * din;
            const uint j = weight ? p - o * din : 0u;
            float acc = 0.0;
            for (uint r = 0u; r < MLP_TILE; ++r) acc += s_d[cur][r][o] * (weight ? tile_layer_input(l, r, j) : 1.0);
            partials[partial_row + off + p] = acc;
        }
        // δ_below[r][j] = [a[r][j] > 0] Σ_o W[o][j] δ[r][o]; at the input, dL/dx[r][j].
        if (l > 0u || pc.input_grads != 0u) {
            for (uint idx = lid; idx < MLP_TILE * din; idx += MLP_WG) {
                const uint r = idx / din, j = idx % din;
                float acc = 0.0;
                for (uint o = 0u; o < dout; ++o) acc += mlp_weights[off + o * din + j] * s_d[cur][r][o];
                if (l > 0u) {
                    s_d[below][r][j] = s_a[l - 1u][r][j] > 0.0 ? acc : 0.0;
                } else if (row0 + r < pc.n) {
                    grad_inputs[(row0 + r) * pc.gin_stride + pc.gin_offset + j] = acc;
                }
            }
        }
        barrier();
    }
}
