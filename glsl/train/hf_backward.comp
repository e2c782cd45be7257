#version 460
// hf_backward: one level of the high-frequency loss's gradient, top level first
// (src/reference/hf_loss.rs): the adjoint of the Haar step applied to
// (dL/dLL from the level above, scale * sign(LH), scale * sign(HL), scale * sign(HH)).
// Reads  the level's input (level 0: rendered - target; above: the pyramid at in_offset), the
//        blocks' validity and, with has_upper, dL/dLL of this level (grad_pyramid at out_offset,
//        written by the level above's pass), scales[level] (hf_reduce).
// Writes level 0: grad_rendered += the gradient (each pixel is in one block, so no two
//        invocations touch one value; an odd last row/column is in no block and untouched);
//        above: dL/d(input) into grad_pyramid at in_offset, 0 for texels in no block.
// One invocation per 2x2 cell of the input, partial cells on an odd edge included (they zero
// their texels' gradient above level 0).
#include "lib/common.glsl"
#include "train/hf_common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
const uint WG = gl_WorkGroupSize.x;
layout(std430, set = 0, binding = 0) readonly buffer Rendered { float rendered[]; };
layout(std430, set = 0, binding = 1) readonly buffer Target { float target[]; };
layout(std430, set = 0, binding = 2) readonly buffer Pyramid { float pyramid[]; };
layout(std430, set = 0, binding = 3) readonly buffer Validity { float validity[]; };
layout(std430, set = 0, binding = 4) readonly buffer Scales { float scales[]; };
layout(std430, set = 0, binding = 5) buffer GradPyramid { float grad_pyramid[]; };
layout(std430, set = 0, binding = 6) buffer GradRendered { float grad_rendered[]; };
layout(push_constant) uniform Push { HfLevel p; } pc;

float value(uint k, uint c) {
    if (pc.p.first != 0u) return rendered[3u * k + c] - target[3u * k + c];
    return pyramid[3u * (pc.p.in_offset + k) + c];
}

// The input gradient of texel k, channel c.
void put(uint k, uint c, float g) {
    if (pc.p.first != 0u) {
        grad_rendered[3u * k + c] += g;
    } else {
        grad_pyramid[3u * (pc.p.in_offset + k) + c] = g;
    }
}

void main() {
    const uint cells_x = (pc.p.in_width + 1u) / 2u;
    const uint cells_y = (pc.p.in_height + 1u) / 2u;
    const uint cell = flat_workgroup_id() * WG + gl_LocalInvocationID.x;
    if (cell >= cells_x * cells_y) return;
    const uint bx = cell % cells_x, by = cell / cells_x;
    const uint x0 = 2u * bx, y0 = 2u * by;
    const uint k0 = y0 * pc.p.in_width + x0;
    if (bx >= pc.p.out_width || by >= pc.p.out_height) {
        // A partial cell on an odd edge: in no block, so no gradient from this level.
        if (pc.p.first == 0u) {
            for (uint dy = 0u; dy < 2u; ++dy) {
                for (uint dx = 0u; dx < 2u; ++dx) {
                    if (x0 + dx < pc.p.in_width && y0 + dy < pc.p.in_height) {
                        for (uint c = 0u; c < 3u; ++c) put(k0 + dy * pc.p.in_width + dx, c, 0.0);
                    }
                }
            }
        }
        return;
    }
    const uint b = by * pc.p.out_width + bx;
    const uint k[4] = uint[4](k0, k0 + 1u, k0 + pc.p.in_width, k0 + pc.p.in_width + 1u);
    const bool ok = validity[pc.p.out_offset + b] > 0.5;
    const float s = scales[pc.p.level];
    for (uint c = 0u; c < 3u; ++c) {
        float g[4] = float[4](0.0, 0.0, 0.0, 0.0);
        if (ok) {
            const vec3 details = haar_details(value(k[0], c), value(k[1], c), value(k[2], c), value(k[3], c));
            const vec3 gd = s * sign(details);
            const float g_ll = pc.p.has_upper != 0u ? grad_pyramid[3u * (pc.p.out_offset + b) + c] : 0.0;
            g[0] = (g_ll + gd.x + gd.y + gd.z) * 0.5;
            g[1] = (g_ll + gd.x - gd.y - gd.z) * 0.5;
            g[2] = (g_ll - gd.x + gd.y - gd.z) * 0.5;
            g[3] = (g_ll - gd.x - gd.y + gd.z) * 0.5;
        }
        for (uint i = 0u; i < 4u; ++i) put(k[i], c, g[i]);
    }
}
