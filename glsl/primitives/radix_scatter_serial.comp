#version 460
// radix_scatter_serial: stable scatter of one LSD radix pass, "serial run" shape for CPUs.
// Reads  keys_in/values_in[0..n) (also as uvec4 views of the same buffers for full quads),
//        block_offsets[digit * num_blocks + tile] (exclusive scan of block_hist).
// Writes keys_out/values_out at each pair's stable destination.
// Shape: invocation l owns the ITEMS consecutive keys [start_l, start_l + ITEMS) of the tile.
// radix_upsweep_serial already counted each invocation's digits into lane_counts; per digit,
// an exclusive scan over the invocations in order plus the tile's global offset gives each
// (invocation, digit) its first destination in a shared [invocation][digit] table; then each
// invocation walks its keys in order and writes each to its row's running position. Keys of
// invocation l precede those of l + 1 in index order and each walks its own in order, so
// equal digits keep input order: stable. No ballots, no atomics, one barrier, 16-byte loads
// where four keys are whole. Reduce-then-scan (see radix_scatter.comp for why no look-back).
// GPUs default to radix_scatter.comp.
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_ITEMS) const uint ITEMS = 512; // a multiple of 4

#ifdef WIDE
WIDE_REF(readonly, KeysIn, uint)
#define keys_in WIDE_AT(KeysIn, 0)
#else
layout(std430, set = 0, binding = 0) readonly buffer KeysIn { uint keys_in[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, KeysIn4, uvec4)
#define keys_in4 WIDE_AT(KeysIn4, 1)
#else
layout(std430, set = 0, binding = 1) readonly buffer KeysIn4 { uvec4 keys_in4[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, ValuesIn, uint)
#define values_in WIDE_AT(ValuesIn, 2)
#else
layout(std430, set = 0, binding = 2) readonly buffer ValuesIn { uint values_in[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, ValuesIn4, uvec4)
#define values_in4 WIDE_AT(ValuesIn4, 3)
#else
layout(std430, set = 0, binding = 3) readonly buffer ValuesIn4 { uvec4 values_in4[]; };
#endif
layout(std430, set = 0, binding = 4) readonly buffer BlockOffsets { uint block_offsets[]; };
layout(std430, set = 0, binding = 7) readonly buffer LaneCounts { uint lane_counts[]; };
#ifdef WIDE
WIDE_REF(writeonly, KeysOut, uint)
#define keys_out WIDE_AT(KeysOut, 5)
#else
layout(std430, set = 0, binding = 5) writeonly buffer KeysOut { uint keys_out[]; };
#endif
#ifdef WIDE
WIDE_REF(writeonly, ValuesOut, uint)
#define values_out WIDE_AT(ValuesOut, 6)
#else
layout(std430, set = 0, binding = 6) writeonly buffer ValuesOut { uint values_out[]; };
#endif
layout(push_constant) uniform Push {
    uint n;
    uint shift;
    uint bits;
    uint num_blocks;
    uint has_values;
} pc;

const uint RADIX = 256;
shared uint s_hist[gl_WorkGroupSize.x * RADIX]; // [invocation][digit]

void put(uint row, uint key, uint value, uint mask) {
    uint slot = row + ((key >> pc.shift) & mask);
    uint dst = s_hist[slot];
    s_hist[slot] = dst + 1;
    keys_out[dst] = key;
    if (pc.has_values != 0) values_out[dst] = value;
}

void main() {
    const uint wg = gl_WorkGroupSize.x;
    const uint lid = gl_LocalInvocationID.x;
    const uint group = flat_workgroup_id();
    const uint radix_used = 1u << pc.bits;
    const uint mask = radix_used - 1u;
    const uint row = lid * RADIX;
    const uint start = group * wg * ITEMS + lid * ITEMS;
    const uint end = min(start + ITEMS, pc.n);
    for (uint d = lid; d < radix_used; d += wg) {
        uint running = block_offsets[d * pc.num_blocks + group];
        for (uint l = 0; l < wg; ++l) {
            s_hist[l * RADIX + d] = running;
            running += lane_counts[(group * wg + l) * RADIX + d];
        }
    }
    barrier();

    uint i = start;
    for (; i + 4 <= end; i += 4) {
        uvec4 k = keys_in4[i >> 2];
        uvec4 v = pc.has_values != 0 ? values_in4[i >> 2] : uvec4(0);
        put(row, k.x, v.x, mask);
        put(row, k.y, v.y, mask);
        put(row, k.z, v.z, mask);
        put(row, k.w, v.w, mask);
    }
    for (; i < end; ++i) put(row, keys_in[i], pc.has_values != 0 ? values_in[i] : 0u, mask);
}
