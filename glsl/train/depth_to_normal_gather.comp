#version 460
// depth_to_normal_gather: second half of d L / d depth (see depth_to_normal_backward), as a
// gather: pixel q sums, in a fixed order, what the normals of its four neighbours (the only
// normals its depth enters) send it. With a = P(x, y+1) - P(x, y-1), b = P(x+1, y) - P(x-1, y)
// and P(q) = depth(q) ray(q): d L / d depth(q) = ray(q) . (g_a(q - row) - g_a(q + row)
// + g_b(q - 1) - g_b(q + 1)). No atomics: deterministic.
// Reads  grad_ab (6 floats per pixel). Writes grad_depth (1 float per pixel, every pixel).
#include "lib/common.glsl"
#include "train/surface_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer GradAb { float grad_ab[]; };
layout(std430, set = 0, binding = 1) writeonly buffer GradDepth { float grad_depth[]; };
layout(push_constant) uniform Push { SurfaceParams p; } pc;

vec3 load(uint i, uint off) {
    return vec3(grad_ab[6 * i + off], grad_ab[6 * i + off + 1], grad_ab[6 * i + off + 2]);
}

void main() {
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= pc.p.width * pc.p.height) return;
    const uint w = pc.p.width;
    const uint x = e % w;
    const uint y = e / w;
    // Neighbours outside the image have no normal; those on the border have a zero one.
    vec3 s = vec3(0.0);
    if (y > 0) s += load(e - w, 0);             // q is the (x, y+1) tap of the pixel above
    if (y + 1 < pc.p.height) s -= load(e + w, 0); // the (x, y-1) tap of the pixel below
    if (x > 0) s += load(e - 1, 3);             // the (x+1, y) tap of the pixel to the left
    if (x + 1 < w) s -= load(e + 1, 3);         // the (x-1, y) tap of the pixel to the right
    grad_depth[e] = dot(surface_ray(pc.p, int(x), int(y)), s);
}
