#version 460
// depth_loss_backward: per pixel, the depth-prior loss's gradient with respect to the frame's
// expected depth and alpha (src/reference/depth_loss.rs: dL/dR, then rendered_backward), times
// lambda.
// Reads  depth, alpha, prior [P]; stats (the patches' coefficients, depth_loss_stats); coef
//        (depth_loss_reduce).
// Writes grad_depth[P], grad_alpha[P]: every pixel (0 where the pixel is not valid), so the
//        buffers need no clearing; with `accumulate` grad_depth gets the gradient added to what
//        it holds (a 2DGS step's surface-loss gradient with respect to the same expected
//        depth), read only then.
// One invocation per pixel.
#include "lib/common.glsl"
#include "train/depth_loss_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Depth { float depth[]; };
layout(std430, set = 0, binding = 1) readonly buffer Alpha { float alpha[]; };
layout(std430, set = 0, binding = 2) readonly buffer Prior { float prior[]; };
layout(std430, set = 0, binding = 3) readonly buffer Stats { float stats[]; };
layout(std430, set = 0, binding = 4) readonly buffer Coef { float coef[]; };
layout(std430, set = 0, binding = 5) buffer GradDepth { float grad_depth[]; };
layout(std430, set = 0, binding = 6) writeonly buffer GradAlpha { float grad_alpha[]; };
layout(push_constant) uniform Push { DepthLossParams p; } pc;

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    const uint width = pc.p.width;
    if (i >= width * pc.p.height) return;
    const float pr = prior[i];
    const float d = depth[i], a = alpha[i];
    float g = 0.0; // dL/dR
    if (pr > 0.0) {
        const float r = rendered_value(d, a, pc.p.disparity);
        if (pc.p.loss == DEPTH_LOSS_ALIGNED) {
            const float e = r - (pc.p.scale * pr + pc.p.offset);
            g = (e > 0.0 ? 1.0 : (e < 0.0 ? -1.0 : 0.0)) * coef[7];
        } else {
            if (coef[0] > 0.5) g -= coef[5] * ((pr - coef[2]) * coef[3] - coef[4] * (r - coef[1]));
            if (pc.p.loss == DEPTH_LOSS_PATCH_PEARSON && coef[6] != 0.0) {
                const uint x = i % width, y = i / width;
                if (x >= pc.p.ox && y >= pc.p.oy) {
                    const uint px = (x - pc.p.ox) / pc.p.side, py = (y - pc.p.oy) / pc.p.side;
                    if (px < pc.p.nx && py < pc.p.ny) {
                        const uint o = SEGMENT_FLOATS * (pc.p.chunks + py * pc.p.nx + px);
                        if (stats[o + 9u] > 0.5) {
                            g -= coef[6] * ((pr - stats[o + 2u]) * stats[o + 7u] - stats[o + 8u] * (r - stats[o + 1u]));
                        }
                    }
                }
            }
        }
    }
    g *= pc.p.lambda;
    float gd = 0.0, ga = 0.0;
    if (pc.p.disparity == 0u) {
        gd = g;
    } else if (d > 0.0) {
        gd = -g * a / (d * d);
        ga = g / d;
    }
    grad_depth[i] = pc.p.accumulate != 0u ? grad_depth[i] + gd : gd;
    grad_alpha[i] = ga;
}
