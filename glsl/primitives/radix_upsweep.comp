#version 460
// radix_upsweep: per-tile digit histogram for one LSD radix-sort pass.
// Reads  keys[0..n); the digit is (key >> shift) & ((1 << bits) - 1), bits <= 8.
// Writes block_hist[digit * num_blocks + tile] for digit < 1 << bits (digit-major, so one
//        exclusive scan of the whole array gives every tile its global scatter base).
// Tiles are WG * ITEMS keys, exactly the tiles radix_scatter uses. Counting uses shared
// atomics into 256 bins; no cross-workgroup communication (reduce-then-scan: see
// radix_scatter.comp for why).
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_ITEMS) const uint ITEMS = 16;

#ifdef WIDE
WIDE_REF(readonly, Keys, uint)
#define keys WIDE_AT(Keys, 0)
#else
layout(std430, set = 0, binding = 0) readonly buffer Keys { uint keys[]; };
#endif
layout(std430, set = 0, binding = 1) writeonly buffer BlockHist { uint block_hist[]; };
layout(push_constant) uniform Push {
    uint n;
    uint shift;
    uint bits;
    uint num_blocks;
} pc;

const uint RADIX = 256;
shared uint s_hist[RADIX];

void main() {
    const uint wg = gl_WorkGroupSize.x;
    const uint lid = gl_LocalInvocationID.x;
    const uint group = flat_workgroup_id();
    const uint base = group * wg * ITEMS;
    const uint radix_used = 1u << pc.bits;
    const uint mask = radix_used - 1u;
    for (uint d = lid; d < RADIX; d += wg) s_hist[d] = 0;
    barrier();
    for (uint k = 0; k < ITEMS; ++k) {
        uint i = base + k * wg + lid;
        if (i < pc.n) atomicAdd(s_hist[(keys[i] >> pc.shift) & mask], 1u);
    }
    barrier();
    for (uint d = lid; d < radix_used; d += wg) block_hist[d * pc.num_blocks + group] = s_hist[d];
}
