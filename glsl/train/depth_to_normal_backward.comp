#version 460
// depth_to_normal_backward: first half of d L / d depth from d L / d depth_normal
// (reference::surface::depth_to_normal_vjp). Per pixel P with a non-zero normal (stencil
// parts a, b, len, n recomputed from the depth map) and incoming g = d L / d n(P):
// g_c = (g - n (g.n)) / len, d L / d a = b x g_c, d L / d b = g_c x a.
// Reads  depth, grad_depth_normal (3 floats per pixel).
// Writes grad_ab[6 P + {0..2}] = d L / d a, grad_ab[6 P + {3..5}] = d L / d b for every pixel
//        (zero where the normal is zero); depth_to_normal_gather turns them into d L / d depth.
// Split in two so every stencil is evaluated once, and the gather needs no atomics.
#include "lib/common.glsl"
#include "train/surface_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Depth { float depth[]; };
layout(std430, set = 0, binding = 1) readonly buffer GradDepthNormal { float grad_depth_normal[]; };
layout(std430, set = 0, binding = 2) writeonly buffer GradAb { float grad_ab[]; };
layout(push_constant) uniform Push { SurfaceParams p; } pc;

#define SURFACE_DEPTH(i) depth[i]
#include "train/surface_stencil.glsl"

void main() {
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= pc.p.width * pc.p.height) return;
    vec3 a, b, n;
    float len;
    vec3 g_a = vec3(0.0);
    vec3 g_b = vec3(0.0);
    if (surface_normal_terms(pc.p, int(e % pc.p.width), int(e / pc.p.width), a, b, len, n)) {
        const vec3 g = vec3(grad_depth_normal[3 * e], grad_depth_normal[3 * e + 1], grad_depth_normal[3 * e + 2]);
        const vec3 g_c = (g - n * dot(g, n)) / len;
        g_a = cross(b, g_c);
        g_b = cross(g_c, a);
    }
    grad_ab[6 * e] = g_a.x;
    grad_ab[6 * e + 1] = g_a.y;
    grad_ab[6 * e + 2] = g_a.z;
    grad_ab[6 * e + 3] = g_b.x;
    grad_ab[6 * e + 4] = g_b.y;
    grad_ab[6 * e + 5] = g_b.z;
}
