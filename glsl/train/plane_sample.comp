#version 460
// plane_sample: the feature planes' features of each row (see train/plane_common.glsl): per
// level, channel c is the sum (pc.product = 0) or the product (1, K-Planes / HexPlane) over
// the level's P planes of the plane's bilinear sample; levels follow each other:
//   out[row * out_stride + out_offset + level * C + c].
// Reads  planes, plane_table, entry_texels, entry_fracs (plane_locate of the same rows).
// Writes those `levels * C` floats of every row (the row's other floats are left alone, so the
//        features can land inside a wider input row, e.g. an MLP's); a row with a non-finite
//        coordinate gets NaN. One invocation per (row, level, group of PLANE_GROUP channels): the
//        row's places are read once per group, and neighbouring invocations read neighbouring
//        floats of a texel.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Planes { float planes[]; };
layout(std430, set = 0, binding = 1) readonly buffer PlaneTable { uint plane_table[]; };
layout(std430, set = 0, binding = 2) readonly buffer EntryTexels { uint entry_texels[]; };
layout(std430, set = 0, binding = 3) readonly buffer EntryFracs { float entry_fracs[]; };
layout(std430, set = 0, binding = 4) buffer Features { float features[]; };
layout(push_constant) uniform Push {
    uint n;
    uint per_level;
    uint levels;
    uint channels;
    uint product;
    uint out_stride;
    uint out_offset;
} pc;

#include "train/plane_common.glsl"

void main() {
    const uint idx = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    const uint groups = (pc.channels + PLANE_GROUP - 1u) / PLANE_GROUP;
    if (idx >= pc.n * pc.levels * groups) return;
    const uint row = idx / (pc.levels * groups), k = idx % (pc.levels * groups);
    const uint level = k / groups, c0 = (k % groups) * PLANE_GROUP;
    const uint cn = min(PLANE_GROUP, pc.channels - c0);
    const uint planes_total = pc.levels * pc.per_level;
    vec4 acc = vec4(pc.product != 0u ? 1.0 : 0.0);
    for (uint p = 0u; p < pc.per_level; ++p) {
        const uint gp = level * pc.per_level + p;
        const uint e = row * planes_total + gp;
        const uint t = entry_texels[e];
        if (t == PLANE_NOWHERE) {
            acc = vec4(uintBitsToFloat(0x7fc00000u));
            break;
        }
        const vec4 s = plane_bilinear4(gp, t, vec2(entry_fracs[2u * e], entry_fracs[2u * e + 1u]), pc.channels, c0, cn);
        acc = pc.product != 0u ? acc * s : acc + s;
    }
    const uint out_base = row * pc.out_stride + pc.out_offset + level * pc.channels + c0;
    for (uint j = 0u; j < PLANE_GROUP; ++j) {
        if (j < cn) features[out_base + j] = acc[j];
    }
}
