#version 460
// radix_upsweep_serial: per-tile digit histogram, "serial run" shape for CPU devices.
// Reads  keys[0..n) (also through keys4, the same buffer viewed as uvec4, for full quads).
// Writes block_hist[digit * num_blocks + tile] for digit < 1 << bits, and each invocation's own
//        counts lane_counts[(tile * WG + invocation) * 256 + digit], which the scatter reads
//        instead of counting its keys a second time.
// Shape: every invocation owns ITEMS consecutive keys and counts them into its own row of
// a [invocation][256] shared histogram with plain (non-atomic) increments; one barrier; the
// rows are summed per digit. On lavapipe each memory access is a per-lane operation, so 16-byte
// loads of 4 keys and atomics-free counting are what make it fast; no ballots, no shared
// atomics, one barrier. On GPUs the strided runs would be uncoalesced: there the default is
// radix_upsweep.comp. Both give identical histograms for the same tile size.
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_ITEMS) const uint ITEMS = 512; // a multiple of 4

#ifdef WIDE
WIDE_REF(readonly, Keys, uint)
#define keys WIDE_AT(Keys, 0)
#else
layout(std430, set = 0, binding = 0) readonly buffer Keys { uint keys[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, Keys4, uvec4)
#define keys4 WIDE_AT(Keys4, 1)
#else
layout(std430, set = 0, binding = 1) readonly buffer Keys4 { uvec4 keys4[]; };
#endif
layout(std430, set = 0, binding = 2) writeonly buffer BlockHist { uint block_hist[]; };
layout(std430, set = 0, binding = 3) writeonly buffer LaneCounts { uint lane_counts[]; };
layout(push_constant) uniform Push {
    uint n;
    uint shift;
    uint bits;
    uint num_blocks;
} pc;

const uint RADIX = 256;
shared uint s_hist[gl_WorkGroupSize.x * RADIX]; // [invocation][digit]

void main() {
    const uint wg = gl_WorkGroupSize.x;
    const uint lid = gl_LocalInvocationID.x;
    const uint group = flat_workgroup_id();
    const uint radix_used = 1u << pc.bits;
    const uint mask = radix_used - 1u;
    const uint row = lid * RADIX;
    for (uint d = 0; d < radix_used; ++d) s_hist[row + d] = 0;

    const uint start = group * wg * ITEMS + lid * ITEMS;
    const uint end = min(start + ITEMS, pc.n);
    uint i = start;
    for (; i + 4 <= end; i += 4) {
        uvec4 k = (keys4[i >> 2] >> pc.shift) & mask;
        s_hist[row + k.x] += 1;
        s_hist[row + k.y] += 1;
        s_hist[row + k.z] += 1;
        s_hist[row + k.w] += 1;
    }
    for (; i < end; ++i) s_hist[row + ((keys[i] >> pc.shift) & mask)] += 1;
    const uint lane_base = (group * wg + lid) * RADIX;
    for (uint d = 0; d < radix_used; ++d) lane_counts[lane_base + d] = s_hist[row + d];
    barrier();

    for (uint d = lid; d < radix_used; d += wg) {
        uint sum = 0;
        for (uint l = 0; l < wg; ++l) sum += s_hist[l * RADIX + d];
        block_hist[d * pc.num_blocks + group] = sum;
    }
}
