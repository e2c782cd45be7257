#version 460
// present_pack: the viewer's last pass. Reads the frame's interleaved RGB floats (`rgb`,
// 3 per pixel, what Renderer::record_frame writes) and writes one 8-bit RGBA or BGRA texel per
// pixel (`texels`, packed little-endian in a u32, alpha 255), which a buffer-to-image copy puts
// into the swapchain image. Quantised exactly as the PNG writer does (src/io/image.rs:
// round(clamp(c, 0, 1) * 255), halves away from zero, NaN -> 0), so a screenshot of the window
// equals `vksplat render` of the same camera byte for byte. A copy moves bytes unconverted, so
// an _SRGB swapchain format shows these sRGB-encoded values as they are, like a _UNORM one.
// One invocation per pixel: the pass is memory-bound and tiny next to the blend.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer Rgb { float rgb[]; };
layout(std430, set = 0, binding = 1) writeonly buffer Texels { uint texels[]; };
layout(push_constant) uniform Push {
    uint pixels;
    // 1: BGRA byte order (B8G8R8A8 formats), 0: RGBA.
    uint bgra;
} pc;

uint quantise(float c) {
    // NaN fails the comparison and becomes 0, as Rust's `NaN as u8`.
    const float x = c >= 0.0 ? min(c, 1.0) * 255.0 : 0.0;
    uint q = uint(x);
    // x - floor(x) is exact in f32, so this is round-half-away-from-zero without the
    // double rounding of floor(x + 0.5).
    if (x - float(q) >= 0.5) q += 1u;
    return q;
}

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.pixels) return;
    const uint r = quantise(rgb[3u * i]);
    const uint g = quantise(rgb[3u * i + 1u]);
    const uint b = quantise(rgb[3u * i + 2u]);
    const uint first = pc.bgra != 0u ? b : r;
    const uint third = pc.bgra != 0u ? r : b;
    texels[i] = first | (g << 8u) | (third << 16u) | (255u << 24u);
}
