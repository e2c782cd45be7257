// lib/camera.glsl: camera helpers of the projections, on FrameParams' world -> camera rows
// (xyz: rotation row, w: translation) and its tile grid: the compensated camera-space centre
// and its sub-ulp depth key (why: render/project.comp's header), the world -> camera rotation,
// the screen radius in pixels and Inria's getRect tile rectangle.
#ifndef VKSPLAT_CAMERA_GLSL
#define VKSPLAT_CAMERA_GLSL

#include "lib/compensated.glsl"
#include "lib/frame_params.glsl"

// Camera-space position of `mean`: each coordinate the compensated row . mean + translation
// (correctly rounded in all but astronomically rare cases); z_residual = exact z - rounded z.
vec3 camera_point_exact(vec4 row0, vec4 row1, vec4 row2, vec3 mean, out float z_residual) {
    const vec2 px = dot2(row0.xyz, row0.w, mean);
    const vec2 py = dot2(row1.xyz, row1.w, mean);
    const vec2 pz = dot2(row2.xyz, row2.w, mean);
    z_residual = pz.y;
    return vec3(px.x, py.x, pz.x);
}

// The sort key's low half for camera depth z > 0 (a normal float) with residual z_residual:
// residual / ulp(z) is in [-0.5, 0.5], mapped monotonically to 16 bits.
uint depth_key_lo(float z, float z_residual) {
    const float ulp = uintBitsToFloat(floatBitsToUint(z) & 0x7f800000u) * 1.1920928955078125e-7;
    const float frac = clamp(z_residual / ulp + 0.5, 0.0, 1.0);
    return min(uint(frac * 65536.0), 65535u);
}

// World -> camera rotation W (W * v = v in camera axes).
mat3 camera_rotation(vec4 row0, vec4 row1, vec4 row2) {
    return transpose(mat3(row0.xyz, row1.xyz, row2.xyz));
}

// Tiles [min, max) per axis (x, y, x_end, y_end) of a screen radius around centre (pixels,
// centres at +0.5): Inria's getRect on integer-centred coordinates, clamped to the grid.
uvec4 tile_rect(vec2 centre, float radius, vec2 grid) {
    const vec2 m = centre - 0.5;
    const vec2 lo = clamp(trunc((m - radius) / float(TILE)), vec2(0.0), grid);
    const vec2 hi = clamp(trunc((m + radius + float(TILE - 1u)) / float(TILE)), vec2(0.0), grid);
    return uvec4(uvec2(lo), uvec2(hi));
}

uint tile_count(uvec4 rect) {
    return (rect.z - rect.x) * (rect.w - rect.y);
}

// The radius as a u32; the largest f32 below 2^32 and above saturate (as the reference's
// `as u32`).
uint radius_u32(float radius) {
    return radius >= 4294967040.0 ? 0xFFFFFFFFu : uint(radius);
}

#endif
