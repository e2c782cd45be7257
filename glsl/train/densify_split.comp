#version 460
// densify_split: turns the gathered copies of split Gaussians into their two samples.
// Reads/writes means[3N'], log_scales[3N'] for rows [first, first + count) of the new scene
// (already gathered from the parents), reads quats[4N'].
// Each row gets mean += R(q) (s * z) with z ~ N(0, I) from a counter-based hash of (seed,
// row), and log_scale -= log(1.6) (Inria: scale / (0.8 * 2)). Deterministic for a seed.
// axes 2 (2DGS surfels): z.z = 0 (the sample stays in the tangent plane, as 2DGS samples
// with std 0 along the normal) and the ignored third log-scale is left untouched.
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/quat.glsl"
#include "lib/random.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
#ifdef WIDE
WIDE_REF(, Means, float)
#define means WIDE_AT(Means, 0)
#else
layout(std430, set = 0, binding = 0) buffer Means { float means[]; };
#endif
#ifdef WIDE
WIDE_REF(, LogScales, float)
#define log_scales WIDE_AT(LogScales, 1)
#else
layout(std430, set = 0, binding = 1) buffer LogScales { float log_scales[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, Quats, vec4)
#define quats WIDE_AT(Quats, 2)
#else
layout(std430, set = 0, binding = 2) readonly buffer Quats { vec4 quats[]; };
#endif
layout(push_constant) uniform Push {
    uint first;
    uint count;
    uint seed;
    uint axes;
} pc;

void main() {
    uint j = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (j >= pc.count) return;
    uint row = pc.first + j;
    uint key = hash_u32(pc.seed ^ hash_u32(row));
    vec3 z = normal3(key);
    if (pc.axes != 3u) z.z = 0.0;
    vec3 s = exp(vec3(log_scales[3 * row], log_scales[3 * row + 1], pc.axes == 3u ? log_scales[3 * row + 2] : 0.0));
    vec4 q = quats[row];
    q = q / max(length(q), 1e-30);
    mat3 R = rotation_from_unit_quat(q);
    vec3 offset = R * (s * z);
    for (uint a = 0; a < 3; ++a) {
        means[3 * row + a] += offset[a];
        if (a < pc.axes) log_scales[3 * row + a] -= log(1.6);
    }
}
