#version 460
// depth_to_normal: the 2DGS normal from a depth map (reference::surface::depth_to_normal).
// Reads  depth (1 float per pixel, camera z).
// Writes depth_normal (3 floats per pixel, camera frame, unit or zero) for every pixel.
// One invocation per pixel: a 5-tap stencil with no reuse worth shared memory (the taps are
// in the cache lines the neighbouring invocations read anyway).
#include "lib/common.glsl"
#include "train/surface_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Depth { float depth[]; };
layout(std430, set = 0, binding = 1) writeonly buffer DepthNormal { float depth_normal[]; };
layout(push_constant) uniform Push { SurfaceParams p; } pc;

#define SURFACE_DEPTH(i) depth[i]
#include "train/surface_stencil.glsl"

void main() {
    const uint e = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (e >= pc.p.width * pc.p.height) return;
    vec3 a, b, n;
    float len;
    surface_normal_terms(pc.p, int(e % pc.p.width), int(e / pc.p.width), a, b, len, n);
    depth_normal[3 * e] = n.x;
    depth_normal[3 * e + 1] = n.y;
    depth_normal[3 * e + 2] = n.z;
}
