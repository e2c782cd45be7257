// lib/mlp.glsl: a small fully connected network evaluated per row by one invocation (the
// residual Gaussian adapter's, glsl/train/adapter_*.comp; meant for any per-row MLP).
// Layers l = 0 .. MLP_LAYERS-1 map mlp_dim(l) inputs to mlp_dim(l+1) outputs, ReLU after every
// layer but the last. Parameters, flat, layer by layer: W_l (dims[l+1] x dims[l], row-major),
// then b_l (dims[l+1]). The widths are specialisation constants, so every loop has a constant
// trip count and the activations can live in registers (on lavapipe a network read from push
// constants ran 2.7x slower: its per-invocation arrays were indexed at run time).
// The including pass declares `float mlp_weights[]` and `MLP_INPUT(row, j)` first.
// Widths: inputs ≤ MLP_MAX_INPUT, every layer's output ≤ MLP_MAX_WIDTH (checked on the host).
#ifndef VKSPLAT_MLP_GLSL
#define VKSPLAT_MLP_GLSL

const uint MLP_MAX_LAYERS = 4u;
const uint MLP_MAX_WIDTH = 64u;
const uint MLP_MAX_INPUT = 128u;
layout(constant_id = SPEC_MLP_LAYERS) const uint MLP_LAYERS = 1u;
layout(constant_id = SPEC_MLP_D0) const uint MLP_D0 = 1u;
layout(constant_id = SPEC_MLP_D1) const uint MLP_D1 = 1u;
layout(constant_id = SPEC_MLP_D2) const uint MLP_D2 = 1u;
layout(constant_id = SPEC_MLP_D3) const uint MLP_D3 = 1u;
layout(constant_id = SPEC_MLP_D4) const uint MLP_D4 = 1u;

// Width l (0: the input).
uint mlp_dim(uint l) {
    return l == 0u ? MLP_D0 : l == 1u ? MLP_D1 : l == 2u ? MLP_D2 : l == 3u ? MLP_D3 : MLP_D4;
}

// Offset of layer l's weights in the flat parameters (its bias follows them).
uint mlp_offset(uint l) {
    uint off = 0u;
    for (uint k = 0u; k < l; ++k) off += mlp_dim(k + 1u) * (mlp_dim(k) + 1u);
    return off;
}

// Every parameter.
uint mlp_params() { return mlp_offset(MLP_LAYERS); }

// Y = W X + b for one layer of DIN inputs and DOUT outputs at OFF (ReLU when RELU).
#define MLP_LAYER(X, Y, DIN, DOUT, OFF, RELU)                                              \
    for (uint o = 0u; o < (DOUT); ++o) {                                                   \
        float acc = mlp_weights[(OFF) + (DOUT) * (DIN) + o];                               \
        for (uint j = 0u; j < (DIN); ++j) acc += mlp_weights[(OFF) + o * (DIN) + j] * X[j]; \
        Y[o] = (RELU) ? max(acc, 0.0) : acc;                                               \
    }

// acts[l][o]: the output of layer l at `row` (ReLU applied but at the last layer).
void mlp_eval(uint row, out float acts[MLP_MAX_LAYERS][MLP_MAX_WIDTH]) {
    float x[MLP_MAX_INPUT];
    for (uint j = 0u; j < MLP_D0; ++j) x[j] = MLP_INPUT(row, j);
    float h0[MLP_MAX_WIDTH], h1[MLP_MAX_WIDTH], h2[MLP_MAX_WIDTH], h3[MLP_MAX_WIDTH];
    MLP_LAYER(x, h0, MLP_D0, MLP_D1, 0u, MLP_LAYERS > 1u)
    if (MLP_LAYERS > 1u) { MLP_LAYER(h0, h1, MLP_D1, MLP_D2, mlp_offset(1u), MLP_LAYERS > 2u) }
    if (MLP_LAYERS > 2u) { MLP_LAYER(h1, h2, MLP_D2, MLP_D3, mlp_offset(2u), MLP_LAYERS > 3u) }
    if (MLP_LAYERS > 3u) { MLP_LAYER(h2, h3, MLP_D3, MLP_D4, mlp_offset(3u), false) }
    acts[0] = h0;
    acts[1] = h1;
    acts[2] = h2;
    acts[3] = h3;
}

#endif
