#version 460
// mlp_backward: the backward of mlp_forward: the parameter gradient summed over rows in a fixed
// order (deterministic: no atomics, no subgroup operations) and, when asked, each row's input
// gradient. Per layer, back to front, dW[o][j] = Σ_rows δ[o] a[j], db[o] = Σ_rows δ[o], with
// δ of the last layer the output gradient and δ_prev[j] = [a_prev[j] > 0] Σ_o W[o][j] δ[o];
// dL/dinput[j] = Σ_o W_0[o][j] δ_0[o].
// Reads  inputs [row * in_stride + in_offset + j], mlp_weights, grad_outputs
//        [row * gout_stride + gout_offset + k].
// Writes partials[group * params + p], one row per workgroup (mlp_grad_reduce adds the rows in
//        order into the gradient); grad_inputs [row * gin_stride + gin_offset + j] (overwritten)
//        when pc.input_grads.
// Shape: as adapter_backward (the same chunking and its reasons): workgroup g takes the chunk
// chunk_base + g of CHUNK rows, one invocation per row; per layer the chunk's deltas and layer
// inputs go to shared memory and the invocations share out the layer's parameters.
#include "lib/common.glsl"

#define CHUNK 32u
layout(local_size_x_id = SPEC_WORKGROUP) in; // the host passes CHUNK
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
#include "lib/mlp.glsl"

shared float s_input[CHUNK][MLP_MAX_INPUT];
shared float s_delta[CHUNK][MLP_MAX_WIDTH];

void main() {
    const uint t = gl_LocalInvocationID.x;
    const uint group = flat_workgroup_id();
    const uint row = group * mlp_params();
    const uint chunk = pc.chunk_base + group;
    const uint i = chunk * CHUNK + t;
    const bool live = i < pc.n;
    float acts[MLP_MAX_LAYERS][MLP_MAX_WIDTH];
    float delta[MLP_MAX_WIDTH];
    if (live) {
        mlp_eval(i, acts);
        for (uint k = 0u; k < mlp_dim(MLP_LAYERS); ++k) delta[k] = grad_outputs[i * pc.gout_stride + pc.gout_offset + k];
    } else {
        for (uint k = 0u; k < MLP_MAX_WIDTH; ++k) delta[k] = 0.0;
    }
    for (uint ll = MLP_LAYERS; ll > 0u; --ll) {
        const uint l = ll - 1u;
        const uint din = mlp_dim(l);
        const uint dout = mlp_dim(l + 1u);
        const uint off = mlp_offset(l);
        for (uint j = 0u; j < din; ++j) {
            s_input[t][j] = !live ? 0.0 : (l == 0u ? MLP_INPUT(i, j) : acts[l - 1u][j]);
        }
        for (uint o = 0u; o < dout; ++o) s_delta[t][o] = delta[o];
        barrier();
        const uint layer_params = dout * (din + 1u);
        for (uint p = t; p < layer_params; p += CHUNK) {
            // p < dout * din: W[o][j]; past it: b[o].
            const bool weight = p < dout * din;
            const uint o = weight ? p / din : p - dout * din;
            const uint j = weight ? p - o * din : 0u;
            float acc = 0.0;
            for (uint g = 0u; g < CHUNK; ++g) acc += s_delta[g][o] * (weight ? s_input[g][j] : 1.0);
            partials[row + off + p] = acc;
        }
        if (live && (l > 0u || pc.input_grads != 0u)) {
            float prev[MLP_MAX_INPUT];
            for (uint j = 0u; j < din; ++j) {
                float acc = 0.0;
                for (uint o = 0u; o < dout; ++o) acc += mlp_weights[off + o * din + j] * delta[o];
                prev[j] = l == 0u || acts[l - 1u][j] > 0.0 ? acc : 0.0;
            }
            if (l > 0u) {
                for (uint j = 0u; j < din; ++j) delta[j] = prev[j];
            } else {
                for (uint j = 0u; j < din; ++j) grad_inputs[i * pc.gin_stride + pc.gin_offset + j] = prev[j];
            }
        }
        barrier();
    }
}
