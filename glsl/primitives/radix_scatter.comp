#version 460
// radix_scatter: the stable scatter of one LSD radix-sort pass over key-value pairs.
// Reads  keys_in/values_in[0..n), block_offsets[digit * num_blocks + tile] (exclusive scan of
//        radix_upsweep's block_hist: where this tile's keys of each digit start globally).
// Writes keys_out/values_out at each pair's stable destination.
//
// Why reduce-then-scan (upsweep histogram, global scan, this scatter) and not one-sweep with
// decoupled look-back: look-back makes a tile wait for its predecessor, which needs a forward
// progress guarantee that lavapipe does not give (workgroups run in chunks on a few threads,
// subgroups as coroutines). Reduce-then-scan never waits across workgroups, costs one extra
// read of the keys per pass, and is equally correct on GPUs.
//
// Stable ranking inside a tile: subgroup s owns ITEMS consecutive chunks of gl_SubgroupSize
// keys, processed in order. For each chunk, lanes with equal digits find each other with one
// ballot per digit bit ("warp-level multi-split"); a lane's rank is the number of equal lanes
// below it plus the subgroup's running count for that digit, kept in a per-subgroup histogram
// in shared memory. Then one exclusive scan across subgroups per digit and the tile's global
// offset turn the per-subgroup counts into destinations. Order = (subgroup, chunk, lane) =
// index order, hence stable. Shared memory: MAX_SUBGROUPS * 256 * 4 bytes, so the host keeps
// the workgroup at <= 16 subgroups (16 KiB). Nothing assumes a subgroup size.
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_ballot : require
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_ITEMS) const uint ITEMS = 16;
layout(constant_id = SPEC_MAX_SUBGROUPS) const uint MAX_SUBGROUPS = 16;

#ifdef WIDE
WIDE_REF(readonly, KeysIn, uint)
#define keys_in WIDE_AT(KeysIn, 0)
#else
layout(std430, set = 0, binding = 0) readonly buffer KeysIn { uint keys_in[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, ValuesIn, uint)
#define values_in WIDE_AT(ValuesIn, 1)
#else
layout(std430, set = 0, binding = 1) readonly buffer ValuesIn { uint values_in[]; };
#endif
layout(std430, set = 0, binding = 2) readonly buffer BlockOffsets { uint block_offsets[]; };
#ifdef WIDE
WIDE_REF(writeonly, KeysOut, uint)
#define keys_out WIDE_AT(KeysOut, 3)
#else
layout(std430, set = 0, binding = 3) writeonly buffer KeysOut { uint keys_out[]; };
#endif
#ifdef WIDE
WIDE_REF(writeonly, ValuesOut, uint)
#define values_out WIDE_AT(ValuesOut, 4)
#else
layout(std430, set = 0, binding = 4) writeonly buffer ValuesOut { uint values_out[]; };
#endif
layout(push_constant) uniform Push {
    uint n;
    uint shift;
    uint bits;
    uint num_blocks;
    uint has_values;
} pc;

const uint RADIX = 256;
shared uint s_hist[MAX_SUBGROUPS * RADIX]; // [subgroup][digit]

void main() {
    const uint wg = gl_WorkGroupSize.x;
    const uint lid = gl_LocalInvocationID.x;
    const uint group = flat_workgroup_id();
    const uint base = group * wg * ITEMS;
    const uint radix_used = 1u << pc.bits;
    const uint mask = radix_used - 1u;
    const uint sg = gl_SubgroupID;
    const uint lane = gl_SubgroupInvocationID;
    const uint sg_size = gl_SubgroupSize;
    const uint hist_base = sg * RADIX;

    for (uint i = lid; i < gl_NumSubgroups * RADIX; i += wg) s_hist[i] = 0;
    barrier();

    const uint sg_start = base + sg * sg_size * ITEMS;
    uint key_reg[ITEMS];
    uint rank_reg[ITEMS];
    for (uint c = 0; c < ITEMS; ++c) {
        uint i = sg_start + c * sg_size + lane;
        bool valid = i < pc.n;
        uint key = valid ? keys_in[i] : 0u;
        uint digit = (key >> pc.shift) & mask;
        uvec4 peers = subgroupBallot(valid);
        for (uint b = 0; b < pc.bits; ++b) {
            bool bit = ((digit >> b) & 1u) != 0u;
            uvec4 vote = subgroupBallot(bit);
            peers &= bit ? vote : ~vote;
        }
        uint below = subgroupBallotBitCount(peers & gl_SubgroupLtMask);
        uint count = subgroupBallotBitCount(peers);
        uint before = valid ? s_hist[hist_base + digit] : 0u;
        subgroupBarrier();
        // The highest equal lane publishes the new running count for this digit.
        if (valid && below + 1u == count) s_hist[hist_base + digit] = before + count;
        subgroupMemoryBarrierShared();
        subgroupBarrier();
        key_reg[c] = key;
        rank_reg[c] = before + below;
    }
    barrier();

    // Per digit: exclusive scan over subgroups, plus where this tile's digit starts globally.
    for (uint d = lid; d < radix_used; d += wg) {
        uint running = block_offsets[d * pc.num_blocks + group];
        for (uint s = 0; s < gl_NumSubgroups; ++s) {
            uint t = s_hist[s * RADIX + d];
            s_hist[s * RADIX + d] = running;
            running += t;
        }
    }
    barrier();

    for (uint c = 0; c < ITEMS; ++c) {
        uint i = sg_start + c * sg_size + lane;
        if (i < pc.n) {
            uint key = key_reg[c];
            uint dst = s_hist[hist_base + ((key >> pc.shift) & mask)] + rank_reg[c];
            keys_out[dst] = key;
            if (pc.has_values != 0) values_out[dst] = values_in[i];
        }
    }
}
