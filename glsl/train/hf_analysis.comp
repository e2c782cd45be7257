#version 460
// hf_analysis: one level of the high-frequency loss's Haar pyramid (src/reference/hf_loss.rs).
// Reads  level 0: rendered, target (interleaved RGB, in_width x in_height) and the mask;
//        above: the previous level's LL (pyramid) and validity at in_offset.
// Writes this level's LL band and block validity at out_offset (every block of the
//        out_width x out_height grid, 0 where invalid), and per workgroup the sum of
//        |LH| + |HL| + |HH| over its valid blocks and channels (partials) and the count of
//        valid blocks (partial_counts), at partial_offset + workgroup.
// One invocation per block; invocation 0 sums the workgroup's shared slots in order (no
// atomics, no subgroup operations), so the result is bit-identical run to run and does not
// depend on the subgroup size.
#include "lib/common.glsl"
#include "train/hf_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
const uint WG = gl_WorkGroupSize.x;
layout(std430, set = 0, binding = 0) readonly buffer Rendered { float rendered[]; };
layout(std430, set = 0, binding = 1) readonly buffer Target { float target[]; };
layout(std430, set = 0, binding = 2) readonly buffer Mask { float mask[]; };
layout(std430, set = 0, binding = 3) buffer Pyramid { float pyramid[]; };
layout(std430, set = 0, binding = 4) buffer Validity { float validity[]; };
layout(std430, set = 0, binding = 5) writeonly buffer Partials { float partials[]; };
layout(std430, set = 0, binding = 6) writeonly buffer PartialCounts { uint partial_counts[]; };
layout(push_constant) uniform Push { HfLevel p; } pc;

shared float s_sum[WG];
shared uint s_count[WG];

// Channel c of input texel k, and whether the texel is valid.
float value(uint k, uint c) {
    if (pc.p.first != 0u) return rendered[3u * k + c] - target[3u * k + c];
    return pyramid[3u * (pc.p.in_offset + k) + c];
}
bool texel_valid(uint k) {
    if (pc.p.first != 0u) return pc.p.has_mask == 0u || mask[k] > 0.5;
    return validity[pc.p.in_offset + k] > 0.5;
}

void main() {
    const uint t = gl_LocalInvocationID.x;
    const uint wg = flat_workgroup_id();
    const uint b = wg * WG + t;
    float sum = 0.0;
    uint count = 0u;
    if (b < pc.p.out_width * pc.p.out_height) {
        const uint bx = b % pc.p.out_width, by = b / pc.p.out_width;
        const uint k0 = (2u * by) * pc.p.in_width + 2u * bx;
        const uint k[4] = uint[4](k0, k0 + 1u, k0 + pc.p.in_width, k0 + pc.p.in_width + 1u);
        const bool ok = texel_valid(k[0]) && texel_valid(k[1]) && texel_valid(k[2]) && texel_valid(k[3]);
        for (uint c = 0u; c < 3u; ++c) {
            const float a = value(k[0], c), bb = value(k[1], c), cc = value(k[2], c), d = value(k[3], c);
            pyramid[3u * (pc.p.out_offset + b) + c] = ok ? (a + bb + cc + d) * 0.5 : 0.0;
            if (ok) {
                const vec3 details = abs(haar_details(a, bb, cc, d));
                sum += details.x + details.y + details.z;
            }
        }
        validity[pc.p.out_offset + b] = ok ? 1.0 : 0.0;
        count = ok ? 1u : 0u;
    }
    s_sum[t] = sum;
    s_count[t] = count;
    barrier();
    if (t == 0u) {
        float total = 0.0;
        uint blocks = 0u;
        for (uint s = 0u; s < WG; ++s) {
            total += s_sum[s];
            blocks += s_count[s];
        }
        partials[pc.p.partial_offset + wg] = total;
        partial_counts[pc.p.partial_offset + wg] = blocks;
    }
}
