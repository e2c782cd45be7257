#version 460
// depth_loss_stats: per segment of valid pixels, the statistics the depth-prior losses need
// (src/reference/depth_loss.rs): count, means of the rendered quantity R and the prior P, the
// centred sums Σr̃², Σp̃², Σr̃p̃, and Σ|R − (s·P + o)|.
// Reads  depth, alpha (the frame's [P] each), prior [P] (0 where the pixel is not valid: prior
//        ≤ 0 or masked out).
// Writes stats[SEGMENT_FLOATS · segment]: segments 0 .. chunks−1 are runs of chunk_pixels
//        pixels in row-major order (merged by depth_loss_reduce into the global statistics);
//        the rest are the patch grid's whole patches (patch-pearson), row-major, each with its
//        own Pearson coefficients (a patch is whole, so one workgroup holds all of it).
// One workgroup per segment. Two walks over the segment's pixels (means, then the centred
// sums: f32 sums of raw squares would cancel), each invocation summing its pixels in order
// and invocation 0 summing the invocations' sums in order: no atomics, no subgroup
// operations, the same bits run to run and at every subgroup size.
#include "lib/common.glsl"
#include "train/depth_loss_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
const uint WG = gl_WorkGroupSize.x;
layout(std430, set = 0, binding = 0) readonly buffer Depth { float depth[]; };
layout(std430, set = 0, binding = 1) readonly buffer Alpha { float alpha[]; };
layout(std430, set = 0, binding = 2) readonly buffer Prior { float prior[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Stats { float stats[]; };
layout(push_constant) uniform Push { DepthLossParams p; } pc;

shared vec4 s_sum[WG];
shared float s_extra[WG];
shared vec3 s_mean; // count, r̄, p̄

// Pixel k (0 .. segment_size) of segment `seg`, or ~0u past it.
uint segment_pixel(uint seg, uint k) {
    if (seg < pc.p.chunks) {
        const uint i = seg * pc.p.chunk_pixels + k;
        return k < pc.p.chunk_pixels && i < pc.p.width * pc.p.height ? i : ~0u;
    }
    const uint q = seg - pc.p.chunks;
    const uint side = pc.p.side;
    if (k >= side * side) return ~0u;
    const uint x = pc.p.ox + (q % pc.p.nx) * side + k % side;
    const uint y = pc.p.oy + (q / pc.p.nx) * side + k / side;
    return y * pc.p.width + x;
}

uint segment_size(uint seg) {
    return seg < pc.p.chunks ? pc.p.chunk_pixels : pc.p.side * pc.p.side;
}

void main() {
    const uint seg = flat_workgroup_id();
    const uint t = gl_LocalInvocationID.x;
    const uint segments = pc.p.chunks + pc.p.nx * pc.p.ny;
    if (seg >= segments) return; // uniform: a whole workgroup past the end of a 2D grid
    const uint size = segment_size(seg);

    // Walk 1: count, Σ R, Σ P (and the aligned residual).
    vec3 acc = vec3(0.0);
    float abs_err = 0.0;
    for (uint k = t; k < size; k += WG) {
        const uint i = segment_pixel(seg, k);
        if (i == ~0u) continue;
        const float pr = prior[i];
        if (!(pr > 0.0)) continue;
        const float r = rendered_value(depth[i], alpha[i], pc.p.disparity);
        acc += vec3(1.0, r, pr);
        abs_err += abs(r - (pc.p.scale * pr + pc.p.offset));
    }
    s_sum[t] = vec4(acc, 0.0);
    s_extra[t] = abs_err;
    barrier();
    if (t == 0u) {
        vec3 total = vec3(0.0);
        for (uint j = 0u; j < WG; ++j) total += s_sum[j].xyz;
        s_mean = vec3(total.x, total.x > 0.0 ? total.yz / total.x : vec2(0.0));
    }
    barrier();
    const vec3 mean = s_mean;

    // Walk 2: the centred sums.
    vec3 centred = vec3(0.0);
    for (uint k = t; k < size; k += WG) {
        const uint i = segment_pixel(seg, k);
        if (i == ~0u) continue;
        const float pr = prior[i];
        if (!(pr > 0.0)) continue;
        const float a = rendered_value(depth[i], alpha[i], pc.p.disparity) - mean.y;
        const float b = pr - mean.z;
        centred += vec3(a * a, b * b, a * b);
    }
    barrier(); // everyone has read s_mean and s_sum before they are reused
    s_sum[t] = vec4(centred, 0.0);
    barrier();
    if (t != 0u) return;
    vec3 c = vec3(0.0);
    float err = 0.0;
    for (uint j = 0u; j < WG; ++j) {
        c += s_sum[j].xyz;
        err += s_extra[j];
    }
    const uint o = SEGMENT_FLOATS * seg;
    stats[o] = mean.x;
    stats[o + 1u] = mean.y;
    stats[o + 2u] = mean.z;
    stats[o + 3u] = c.x;
    stats[o + 4u] = c.y;
    stats[o + 5u] = c.z;
    stats[o + 6u] = err;
    // A patch's own coefficients (reference pearson_into): undefined with fewer than two
    // pixels or a constant prior.
    float inv_q = 0.0, corr_over_srr = 0.0, defined_ = 0.0;
    if (seg >= pc.p.chunks && mean.x >= 2.0 && !prior_constant(c.y, mean.x, mean.z)) {
        const float srr = c.x + mean.x * PEARSON_EPS;
        const float q = sqrt(srr * c.y);
        inv_q = 1.0 / q;
        corr_over_srr = c.z / q / srr;
        defined_ = 1.0;
    }
    stats[o + 7u] = inv_q;
    stats[o + 8u] = corr_over_srr;
    stats[o + 9u] = defined_;
}
