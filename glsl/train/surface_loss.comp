#version 460
// surface_loss: the per-pixel part of the 2DGS surface regularizers (reference::surface):
// normal error e = 1 - alpha (n_rendered . n_depth) with alpha detached, and the distortion.
// Reads  normal (rendered, 3 floats per pixel), depth_normal (from depth_to_normal, 3 per
//        pixel), alpha, distortion (1 per pixel each); a term whose flag is off is not read.
// Writes with SURFACE_NORMAL: grad_normal = -lambda_normal alpha n_depth / count and, with
//        SURFACE_DEPTH_GRADIENT too, grad_depth_normal = -lambda_normal alpha n_rendered / count
//        (for depth_to_normal_backward); with SURFACE_DISTORTION: grad_distortion =
//        lambda_dist / count; always partials[2 * group + {0, 1}] = (sum of e, sum of
//        distortion) over the workgroup's pixels (zero for a term that is off), reduced in a
//        fixed order by surface_reduce (no float atomics: bit-identical run to run).
// PIXELS_PER_INVOCATION pixels per invocation (fewer workgroups: the barrier and the partial
// count shrink); subgroup sums, then one shared slot per subgroup, in a fixed order.
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#include "lib/common.glsl"
#include "train/surface_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(constant_id = SPEC_MAX_SUBGROUPS) const uint MAX_SUBGROUPS = 64;
layout(constant_id = SPEC_PIXELS) const uint PIXELS_PER_INVOCATION = 4;
layout(std430, set = 0, binding = 0) readonly buffer Normal { float normal[]; };
layout(std430, set = 0, binding = 1) readonly buffer DepthNormal { float depth_normal[]; };
layout(std430, set = 0, binding = 2) readonly buffer Alpha { float alpha[]; };
layout(std430, set = 0, binding = 3) readonly buffer Distortion { float distortion[]; };
layout(std430, set = 0, binding = 4) writeonly buffer GradNormal { float grad_normal[]; };
layout(std430, set = 0, binding = 5) writeonly buffer GradDepthNormal { float grad_depth_normal[]; };
layout(std430, set = 0, binding = 6) writeonly buffer GradDistortion { float grad_distortion[]; };
layout(std430, set = 0, binding = 7) writeonly buffer Partials { float partials[]; };
layout(push_constant) uniform Push { SurfaceParams p; } pc;

shared float s_err[MAX_SUBGROUPS];
shared float s_dist[MAX_SUBGROUPS];

// Per-pixel work; adds the pixel's error and distortion to the invocation's sums.
void pixel(uint e, inout float err, inout float dist) {
    if ((pc.p.flags & SURFACE_NORMAL) != 0u) {
        const vec3 nr = vec3(normal[3 * e], normal[3 * e + 1], normal[3 * e + 2]);
        const vec3 nd = vec3(depth_normal[3 * e], depth_normal[3 * e + 1], depth_normal[3 * e + 2]);
        const float a = alpha[e];
        err += 1.0 - a * dot(nr, nd);
        const float k = -pc.p.lambda_normal * a * pc.p.inv_count;
        grad_normal[3 * e] = k * nd.x;
        grad_normal[3 * e + 1] = k * nd.y;
        grad_normal[3 * e + 2] = k * nd.z;
        if ((pc.p.flags & SURFACE_DEPTH_GRADIENT) != 0u) {
            grad_depth_normal[3 * e] = k * nr.x;
            grad_depth_normal[3 * e + 1] = k * nr.y;
            grad_depth_normal[3 * e + 2] = k * nr.z;
        }
    }
    if ((pc.p.flags & SURFACE_DISTORTION) != 0u) {
        dist += distortion[e];
        grad_distortion[e] = pc.p.lambda_dist * pc.p.inv_count;
    }
}

void main() {
    const uint group = flat_workgroup_id();
    const uint count = pc.p.width * pc.p.height;
    // The workgroup covers PIXELS_PER_INVOCATION consecutive blocks of its size; invocation i
    // takes pixel i of each block (adjacent invocations read adjacent pixels).
    const uint first = group * gl_WorkGroupSize.x * PIXELS_PER_INVOCATION + gl_LocalInvocationID.x;
    float err = 0.0;
    float dist = 0.0;
    for (uint j = 0; j < PIXELS_PER_INVOCATION; ++j) {
        const uint e = first + j * gl_WorkGroupSize.x;
        if (e < count) pixel(e, err, dist);
    }
    err = subgroupAdd(err);
    dist = subgroupAdd(dist);
    if (subgroupElect()) {
        s_err[gl_SubgroupID] = err;
        s_dist[gl_SubgroupID] = dist;
    }
    barrier();
    if (gl_LocalInvocationID.x == 0) {
        float te = 0.0, td = 0.0;
        for (uint i = 0; i < gl_NumSubgroups; ++i) {
            te += s_err[i];
            td += s_dist[i];
        }
        partials[2 * group] = te;
        partials[2 * group + 1] = td;
    }
}
