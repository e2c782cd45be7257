#version 460
// feature_decode: the 1x1 feature decoder of Feature 3DGS's speed-up mode, a per-pixel linear
// map from the C rendered channels to K: decoded[k][p] = sum_c W[k][c] features[c][p] + b[k].
// Reads  features [C x P] (channel-major, P = H W pixels), params = [W (K x C, row-major) | b (K)]
//        (one buffer, so one Adam step trains both).
// Writes decoded [K x P].
// One invocation per output element (k, p): neighbouring invocations read neighbouring pixels
// of each channel plane (coalesced) and the same weight (broadcast). The channel sum runs in
// order c = 0..C-1, then the bias is added (the f64 reference's order).
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Features { float features[]; };
layout(std430, set = 0, binding = 1) readonly buffer Params { float params[]; };
layout(std430, set = 0, binding = 2) writeonly buffer Decoded { float decoded[]; };
layout(push_constant) uniform Push {
    uint pixels;
    uint in_channels;
    uint out_channels;
} pc;

void main() {
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= pc.out_channels * pc.pixels) return;
    const uint k = e / pc.pixels;
    const uint p = e - k * pc.pixels;
    const uint row = k * pc.in_channels;
    float acc = 0.0;
    for (uint c = 0; c < pc.in_channels; ++c) acc += params[row + c] * features[c * pc.pixels + p];
    decoded[e] = acc + params[pc.out_channels * pc.in_channels + k];
}
