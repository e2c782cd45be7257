#version 460
// surfel_maps: the 2DGS training step's glue between the renderer and the surface losses,
// one invocation per pixel, no shared memory (pure per-element maps).
// mode 0 reads normal_distortion[4P] (the renderer's vec4 per pixel: Σwn camera frame, then
//        the distortion), depth[P] (expected depth Σwz/Σw) and median[P]; writes normal[3P]
//        (interleaved xyz, the layout SurfaceLoss and PixelGradients use), distortion[P] and
//        surf_depth[P] = (1 − r)·depth + r·median (2DGS `depth_ratio` r).
// mode 1 splits grad_surf_depth[P] = d L / d surf_depth (in place) into d L / d expected depth
//        (1 − r)·grad there and d L / d median depth r·grad into grad_median_depth[P] (the
//        renderer's backward takes both). Each mode's buffers have their own bindings; the
//        other mode's are bound but not touched.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer NormalDistortion { vec4 normal_distortion[]; };
layout(std430, set = 0, binding = 1) readonly buffer Depth { float depth[]; };
layout(std430, set = 0, binding = 2) readonly buffer Median { float median[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Normal { float normal[]; };
layout(std430, set = 0, binding = 4) writeonly buffer Distortion { float distortion[]; };
layout(std430, set = 0, binding = 5) writeonly buffer SurfDepth { float surf_depth[]; };
layout(std430, set = 0, binding = 6) buffer GradSurfDepth { float grad_surf_depth[]; };
layout(std430, set = 0, binding = 7) writeonly buffer GradMedianDepth { float grad_median_depth[]; };
layout(push_constant) uniform Push {
    uint n;
    uint mode;
    float ratio;
} pc;

void main() {
    uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n) return;
    if (pc.mode == 1u) {
        const float g = grad_surf_depth[i];
        grad_surf_depth[i] = (1.0 - pc.ratio) * g;
        grad_median_depth[i] = pc.ratio * g;
        return;
    }
    vec4 nd = normal_distortion[i];
    normal[3 * i] = nd.x;
    normal[3 * i + 1] = nd.y;
    normal[3 * i + 2] = nd.z;
    distortion[i] = nd.w;
    // Exactly the expected (r = 0) or the median (r = 1) depth at the ends.
    float r = pc.ratio;
    surf_depth[i] = r == 0.0 ? depth[i] : (r == 1.0 ? median[i] : (1.0 - r) * depth[i] + r * median[i]);
}
