// train/mlp_rows_forward.glsl: mlp_forward and mlp_forward_shared share this body: a small
// MLP (lib/mlp.glsl: ReLU hidden layers, a linear last layer) applied to each row of a strided
// buffer, outputs into another:
//   outputs[row * out_stride + out_offset + k] = MLP(inputs[row * in_stride + in_offset + j]).
// Reads  inputs, the network's parameters (lib/mlp.glsl's flat layout).
// Writes the rows' dims[last] outputs (the rows' other floats are left alone). One invocation
//        per row, activations in registers. With MLP_SHARED_WEIGHTS the workgroup first copies
//        the parameters into shared memory (every invocation reads every weight), an array of
//        exactly the network's size (the specialisation constant MLP_SHARED_FLOATS, which the
//        host sets when it fits the device's shared memory), else they are read from the
//        buffer.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Inputs { float inputs[]; };
#ifdef MLP_SHARED_WEIGHTS
layout(constant_id = SPEC_MLP_SHARED) const uint MLP_SHARED_FLOATS = 1u;
layout(std430, set = 0, binding = 1) readonly buffer MlpWeights { float mlp_params_buffer[]; };
shared float mlp_weights[MLP_SHARED_FLOATS];
#else
layout(std430, set = 0, binding = 1) readonly buffer MlpWeights { float mlp_weights[]; };
#endif
layout(std430, set = 0, binding = 2) buffer Outputs { float outputs[]; };
layout(push_constant) uniform Push {
    uint n;
    uint in_stride;
    uint in_offset;
    uint out_stride;
    uint out_offset;
} pc;

#define MLP_INPUT(row, j) inputs[(row) * pc.in_stride + pc.in_offset + (j)]
#include "lib/mlp.glsl"

void main() {
#ifdef MLP_SHARED_WEIGHTS
    for (uint p = gl_LocalInvocationID.x; p < mlp_params(); p += gl_WorkGroupSize.x) mlp_weights[p] = mlp_params_buffer[p];
    barrier();
#endif
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n) return;
    float acts[MLP_MAX_LAYERS][MLP_MAX_WIDTH];
    mlp_eval(i, acts);
    const uint last = MLP_LAYERS - 1u;
    const uint base = i * pc.out_stride + pc.out_offset;
    for (uint k = 0u; k < mlp_dim(MLP_LAYERS); ++k) outputs[base + k] = acts[last][k];
}
