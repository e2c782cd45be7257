// lib/mlp.glsl: a small fully connected network evaluated per row by one invocation (the
// residual Gaussian adapter's, glsl/train/adapter_*.comp; meant for any per-row MLP).
// Layers l = 0 .. pc.layers-1 map pc.dims[l] inputs to pc.dims[l+1] outputs, ReLU after every
// layer but the last. Parameters, flat, layer by layer: W_l (dims[l+1] x dims[l], row-major),
// then b_l (dims[l+1]). The including pass declares `float mlp_weights[]`, push constants
// `pc.layers` and `pc.dims[]`, and `MLP_INPUT(row, j)` before including this file.
// Widths: inputs ≤ MLP_MAX_INPUT, every layer's output ≤ MLP_MAX_WIDTH (checked on the host).
#ifndef VKSPLAT_MLP_GLSL
#define VKSPLAT_MLP_GLSL

const uint MLP_MAX_LAYERS = 4u;
const uint MLP_MAX_WIDTH = 64u;
const uint MLP_MAX_INPUT = 128u;

// acts[l][o]: the output of layer l at `row` (ReLU applied but at the last layer).
void mlp_eval(uint row, out float acts[MLP_MAX_LAYERS][MLP_MAX_WIDTH]) {
    uint off = 0u;
    for (uint l = 0u; l < pc.layers; ++l) {
        const uint din = pc.dims[l];
        const uint dout = pc.dims[l + 1u];
        for (uint o = 0u; o < dout; ++o) {
            float acc = mlp_weights[off + dout * din + o];
            const uint w = off + o * din;
            if (l == 0u) {
                for (uint j = 0u; j < din; ++j) acc += mlp_weights[w + j] * MLP_INPUT(row, j);
            } else {
                for (uint j = 0u; j < din; ++j) acc += mlp_weights[w + j] * acts[l - 1u][j];
            }
            acts[l][o] = (l + 1u < pc.layers) ? max(acc, 0.0) : acc;
        }
        off += dout * (din + 1u);
    }
}

#endif
