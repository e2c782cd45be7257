// train/plane_backward_body.glsl: plane_backward (float atomics) and plane_backward_cas (a
// compare-and-swap loop) share this body: the gradient of plane_sample with respect to the
// plane texels, scattered by atomics (several rows share a texel):
//   dL/dplane_p[texel, c] += w_texel · g · (product ? Π_{q≠p} s_q : 1),
// g = dL/dfeature of (row, level, c), s_q the level's samples, w_texel the bilinear weight.
// Reads  planes (for the product's other factors), plane_table, entry_texels, entry_fracs
//        (plane_locate of the rows the features were sampled at), grad_features
//        [row * grad_stride + grad_offset + level * C + c].
// Writes grad_planes (added into: the host zeroes it first). One invocation per
//        (row, level, channel group), as plane_sample; rows with a non-finite coordinate add
//        nothing.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Planes { float planes[]; };
layout(std430, set = 0, binding = 1) readonly buffer PlaneTable { uint plane_table[]; };
layout(std430, set = 0, binding = 2) readonly buffer EntryTexels { uint entry_texels[]; };
layout(std430, set = 0, binding = 3) readonly buffer EntryFracs { float entry_fracs[]; };
layout(std430, set = 0, binding = 4) readonly buffer GradFeatures { float grad_features[]; };
#ifdef ATOMIC_FLOAT
layout(std430, set = 0, binding = 5) buffer GradPlanes { float grad_planes[]; };
#else
layout(std430, set = 0, binding = 5) buffer GradPlanes { uint grad_planes[]; };
#endif
layout(push_constant) uniform Push {
    uint n;
    uint per_level;
    uint levels;
    uint channels;
    uint product;
    uint grad_stride;
    uint grad_offset;
} pc;

#include "train/plane_common.glsl"

const uint MAX_PER_LEVEL = 6u;

void add_grad(uint idx, float v) {
#ifdef ATOMIC_FLOAT
    atomicAdd(grad_planes[idx], v);
#else
    uint old = grad_planes[idx];
    for (;;) {
        const uint assumed = old;
        old = atomicCompSwap(grad_planes[idx], assumed, floatBitsToUint(uintBitsToFloat(assumed) + v));
        if (old == assumed) break;
    }
#endif
}

void main() {
    const uint idx = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    const uint groups = (pc.channels + PLANE_GROUP - 1u) / PLANE_GROUP;
    if (idx >= pc.n * pc.levels * groups) return;
    const uint row = idx / (pc.levels * groups), k = idx % (pc.levels * groups);
    const uint level = k / groups, c0 = (k % groups) * PLANE_GROUP;
    const uint cn = min(PLANE_GROUP, pc.channels - c0);
    const uint grad_base = row * pc.grad_stride + pc.grad_offset + level * pc.channels + c0;
    vec4 g = vec4(0.0);
    for (uint j = 0u; j < PLANE_GROUP; ++j) {
        if (j < cn) g[j] = grad_features[grad_base + j];
    }
    if (all(equal(g, vec4(0.0)))) return;
    const uint planes_total = pc.levels * pc.per_level;
    const uint first = row * planes_total + level * pc.per_level;
    vec4 s[MAX_PER_LEVEL];
    for (uint p = 0u; p < pc.per_level; ++p) {
        const uint e = first + p;
        const uint t = entry_texels[e];
        if (t == PLANE_NOWHERE) return;
        s[p] = pc.product != 0u
            ? plane_bilinear4(level * pc.per_level + p, t, vec2(entry_fracs[2u * e], entry_fracs[2u * e + 1u]), pc.channels, c0, cn)
            : vec4(1.0);
    }
    for (uint p = 0u; p < pc.per_level; ++p) {
        vec4 gs = g;
        if (pc.product != 0u) {
            for (uint q = 0u; q < pc.per_level; ++q) {
                if (q != p) gs *= s[q];
            }
        }
        const uint gp = level * pc.per_level + p;
        const uint e = first + p;
        const uint ru = plane_ru(gp);
        const float fx = entry_fracs[2u * e], fy = entry_fracs[2u * e + 1u];
        const uint base = plane_offset(gp) + entry_texels[e] * pc.channels + c0;
        const uint up = ru * pc.channels;
        const vec4 w = vec4((1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy);
        const uint corner[4] = uint[4](0u, pc.channels, up, up + pc.channels);
        for (uint q = 0u; q < 4u; ++q) {
            for (uint j = 0u; j < PLANE_GROUP; ++j) {
                if (j < cn) add_grad(base + corner[q] + j, w[q] * gs[j]);
            }
        }
    }
}
