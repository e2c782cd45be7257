#version 460
// adapter_backward: the adapter's parameter gradient from the scene's parameter gradients,
// summed over Gaussians in a fixed order (deterministic: no atomics, no subgroup operations).
// dL/dr_k = s_k dL/dparam_k (adapter_forward's residuals), backpropagated through the network
// (recomputed here, lib/mlp.glsl); per layer dW[o][j] = sum_i delta_i[o] a_i[j], db[o] =
// sum_i delta_i[o].
// Reads  inputs [n x dims[0]], mlp_weights, grad_means [3n], grad_log_scales [3n],
//        grad_quats [4n], grad_opacity_logits [n], grad_sh [n x sh_stride] (its DC).
// Writes partials[group * params + p] (p: the flat parameter index), one row per workgroup;
//        mlp_grad_reduce adds the rows in order into the gradient.
// Shape: workgroup g takes the chunk of CHUNK Gaussians chunk_base + g (one invocation per
// Gaussian; a workgroup past the last chunk writes zeros); per layer, back to front, the chunk's
// deltas and layer inputs go to shared memory and the invocations then share out the layer's
// parameters, each summing its parameters over the chunk into the workgroup's row. The host
// walks the chunks in dispatches of at most 256 workgroups, each followed by the reduce, so the
// partial rows stay small. (One chunk per workgroup: a loop over several chunks with the
// barriers inside it gave wrong sums on lavapipe for networks whose activations spill.)
#include "lib/common.glsl"

#define CHUNK 32u
layout(local_size_x_id = SPEC_WORKGROUP) in; // the host passes CHUNK
layout(std430, set = 0, binding = 0) readonly buffer Inputs { float inputs[]; };
layout(std430, set = 0, binding = 1) readonly buffer MlpWeights { float mlp_weights[]; };
layout(std430, set = 0, binding = 2) readonly buffer GradMeans { float grad_means[]; };
layout(std430, set = 0, binding = 3) readonly buffer GradLogScales { float grad_log_scales[]; };
layout(std430, set = 0, binding = 4) readonly buffer GradQuats { float grad_quats[]; };
layout(std430, set = 0, binding = 5) readonly buffer GradOpacityLogits { float grad_opacity_logits[]; };
layout(std430, set = 0, binding = 6) readonly buffer GradSh { float grad_sh[]; };
layout(std430, set = 0, binding = 7) buffer Partials { float partials[]; };
layout(push_constant) uniform Push {
    uint n;
    uint sh_stride;
    uint chunk_base;
    float scale[5];
} pc;

#define MLP_INPUT(row, j) inputs[(row) * MLP_D0 + (j)]
#include "lib/mlp.glsl"
#include "train/adapter_common.glsl"

shared float s_input[CHUNK][MLP_MAX_INPUT];
shared float s_delta[CHUNK][MLP_MAX_WIDTH];

float residual_grad(uint i, uint k) {
    if (k < 3u) return grad_means[3u * i + k];
    if (k < 6u) return grad_log_scales[3u * i + k - 3u];
    if (k < 10u) return grad_quats[4u * i + k - 6u];
    if (k < 11u) return grad_opacity_logits[i];
    return grad_sh[i * pc.sh_stride + k - 11u];
}

void main() {
    const uint t = gl_LocalInvocationID.x;
    const uint group = flat_workgroup_id();
    const uint row = group * mlp_params();
    {
        const uint chunk = pc.chunk_base + group;
        const uint i = chunk * CHUNK + t;
        const bool live = i < pc.n;
        float acts[MLP_MAX_LAYERS][MLP_MAX_WIDTH];
        float delta[MLP_MAX_WIDTH];
        if (live) {
            mlp_eval(i, acts);
            for (uint k = 0u; k < ADAPTER_OUT; ++k) delta[k] = adapter_scale(k) * residual_grad(i, k);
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
                const uint e = row + off + p;
                partials[e] = acc;
            }
            if (l > 0u && live) {
                float prev[MLP_MAX_WIDTH];
                for (uint j = 0u; j < din; ++j) {
                    float acc = 0.0;
                    for (uint o = 0u; o < dout; ++o) acc += mlp_weights[off + o * din + j] * delta[o];
                    prev[j] = acts[l - 1u][j] > 0.0 ? acc : 0.0;
                }
                for (uint j = 0u; j < din; ++j) delta[j] = prev[j];
            }
            barrier();
        }
    }
}
