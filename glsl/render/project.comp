#version 460
// project: the geometric half of 3DGS preprocessing (Inria's preprocessCUDA), one invocation
// per Gaussian.
// Reads  params (camera, image), means[3N], log_scales[3N], quats[4N] (w,x,y,z, unnormalised),
//        opacity_logits[N] (raw, pre-activation SoA; see DESIGN).
// Writes depths[N] (camera z), means2d[2N] (pixels, centres at +0.5), conic_opacity[4N]
//        (inverse 2D covariance a,b,c and sigmoid opacity), radii[N] (ceil(3 sqrt(lambda_max))),
//        tile_rects[4N] (tiles [min, max) per axis), tiles_touched[N], cull_reasons[N], and
//        depth_keys_lo[N]: the low half of the depth sort key (below).
//        A culled Gaussian gets zeros everywhere and a nonzero cull reason.
// Semantics are reference::render3dgs (Inria): near cull at z <= near, the EWA Jacobian at x/z,
// y/z clamped to +-1.3 tan(half-fov), +0.3 low-pass, det <= 0 culled, radius from
// lambda_max = mid + sqrt(max(0.1, mid^2 - det)), Inria's getRect on u - 0.5 coordinates, and
// every input or intermediate that is not finite culls (checked on the bit pattern). SH inputs
// and the colour are checked by sh_color, which runs next and may cull as well.
// Camera models (params.modes.z): pinhole as above; orthographic (mean2d = f xy + c, J = [[fx,
// 0, 0], [0, fy, 0]]) and Kannala-Brandt fisheye (lib/camera.glsl; a point where the
// distortion folds back is culled as outside) use their exact Jacobian, unclamped.
// Antialiased mode (params.modes.x = 1; Mip-Splatting's 2D filter, gsplat's "antialiased"): the
// opacity written is sigmoid(logit) * sqrt(det(M M^T) / det(M M^T + low-pass I)), the filter's
// energy compensation, so the dilation stops inflating Gaussians smaller than a pixel; both
// determinants come from the Cauchy-Binet minors below (no cancellation for flat Gaussians).
// Mip-Splatting's 3D filter (params.modes.y = 1, filter_3d[N] bound): the scales become
// sqrt(s^2 + f^2) and the opacity is multiplied by prod_k s_k / sqrt(s_k^2 + f^2) (a product of
// ratios, so no over- or underflow); a non-finite f culls as non-finite input.
// Numerics, chosen so f32 tracks the f64 reference closely: the 2D covariance is M M^T with
// M = T R S (never forming the 3D covariance's products twice), its determinant comes from
// Cauchy-Binet (a sum of squared 2x2 minors plus the low-pass terms) instead of a*c - b*b, and
// mid^2 - det is evaluated as ((a - c) / 2)^2 + b^2. For a flat Gaussian seen edge-on a*c - b*b
// loses most of its digits in f32; these forms lose none. Quaternion and view direction are
// normalised after dividing by their largest component (no underflow or overflow). The 3D
// covariance is still formed, only to cull exactly where the reference culls it (an entry above
// f32 range).
// The camera-space position is a compensated dot product (Dot2: Dekker's error-free products
// and TwoSum), so it is the correctly rounded f32 of the exact value in all but
// astronomically rare cases: no cancellation error when the scene sits far from the world
// origin, and depths that order exactly as the f64 reference's. Its residual (exact - rounded,
// at most half an ulp) becomes depth_keys_lo, 16 bits of sub-ulp position, so sorting by
// (f32 depth bits, depth_keys_lo) orders Gaussians whose f32 depths tie as the f64 reference
// does instead of by index (real scenes have ~100 such ties per view; they changed pixels by
// up to 6e-4).
// No shared memory, no subgroup operations: plain per-element work.
#include "lib/wide.glsl"
#include "lib/common.glsl"
#include "lib/frame_params.glsl"
#include "lib/camera.glsl"
#include "lib/quat.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;

layout(std430, set = 0, binding = 0) readonly buffer Params { FrameParams params; };
#ifdef WIDE
WIDE_REF(readonly, Means, float)
#define means WIDE_AT(Means, 1)
#else
layout(std430, set = 0, binding = 1) readonly buffer Means { float means[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, LogScales, float)
#define log_scales WIDE_AT(LogScales, 2)
#else
layout(std430, set = 0, binding = 2) readonly buffer LogScales { float log_scales[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, Quats, float)
#define quats WIDE_AT(Quats, 3)
#else
layout(std430, set = 0, binding = 3) readonly buffer Quats { float quats[]; };
#endif
layout(std430, set = 0, binding = 4) readonly buffer OpacityLogits { float opacity_logits[]; };
layout(std430, set = 0, binding = 5) writeonly buffer Depths { float depths[]; };
layout(std430, set = 0, binding = 6) writeonly buffer Means2d { vec2 means2d[]; };
#ifdef WIDE
WIDE_REF(writeonly, ConicOpacity, vec4)
#define conic_opacity WIDE_AT(ConicOpacity, 7)
#else
layout(std430, set = 0, binding = 7) writeonly buffer ConicOpacity { vec4 conic_opacity[]; };
#endif
layout(std430, set = 0, binding = 8) writeonly buffer Radii { uint radii[]; };
#ifdef WIDE
WIDE_REF(writeonly, TileRects, uvec4)
#define tile_rects WIDE_AT(TileRects, 9)
#else
layout(std430, set = 0, binding = 9) writeonly buffer TileRects { uvec4 tile_rects[]; };
#endif
layout(std430, set = 0, binding = 10) writeonly buffer TilesTouched { uint tiles_touched[]; };
layout(std430, set = 0, binding = 11) writeonly buffer CullReasons { uint cull_reasons[]; };
layout(std430, set = 0, binding = 12) writeonly buffer DepthKeysLo { uint depth_keys_lo[]; };
// Read only when params.modes.y = 1 (otherwise any buffer is bound).
layout(std430, set = 0, binding = 13) readonly buffer Filter3d { float filter_3d[]; };

void cull(uint i, uint reason) {
    depths[i] = 0.0;
    means2d[i] = vec2(0.0);
    conic_opacity[i] = vec4(0.0);
    radii[i] = 0u;
    tile_rects[i] = uvec4(0u);
    tiles_touched[i] = 0u;
    cull_reasons[i] = reason;
    depth_keys_lo[i] = 0u;
}

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= params.counts.x) return;

    const vec3 mean = vec3(means[3 * i], means[3 * i + 1], means[3 * i + 2]);
    const vec3 log_scale = vec3(log_scales[3 * i], log_scales[3 * i + 1], log_scales[3 * i + 2]);
    const vec4 q_raw = vec4(quats[4 * i], quats[4 * i + 1], quats[4 * i + 2], quats[4 * i + 3]);
    const float logit = opacity_logits[i];
    const float filter_sd = params.modes.y != 0u ? filter_3d[i] : 0.0;
    if (!(finite3(mean) && finite3(log_scale) && finite4(q_raw) && finite1(logit) && finite1(filter_sd))) {
        cull(i, CULL_NON_FINITE);
        return;
    }

    // Camera space (the affine part of world->camera, as Inria's transformPoint4x3).
    float z_residual;
    const vec3 p = camera_point_exact(params.w2c_row0, params.w2c_row1, params.w2c_row2, mean, z_residual);
    if (!finite3(p)) {
        cull(i, CULL_NON_FINITE);
        return;
    }
    if (p.z <= params.clip.x) {
        cull(i, CULL_NEAR);
        return;
    }

    // Rotation from the normalised quaternion.
    const float q_max = quat_max_abs(q_raw);
    if (!(q_max > 0.0)) {
        cull(i, CULL_NON_FINITE); // a zero quaternion cannot be normalised
        return;
    }
    const vec4 q = normalize(q_raw / q_max);
    const mat3 R = rotation_from_unit_quat(q);
    vec3 s = exp(log_scale);
    float filter_factor = 1.0;
    if (params.modes.y != 0u && filter_sd != 0.0) {
        const vec3 smoothed = sqrt(s * s + filter_sd * filter_sd);
        filter_factor = (s.x / smoothed.x) * (s.y / smoothed.y) * (s.z / smoothed.z);
        s = smoothed;
    }
    const mat3 RS = mat3(R[0] * s.x, R[1] * s.y, R[2] * s.z);
    // The reference culls when an entry of Sigma = (RS)(RS)^T leaves f32 range.
    const mat3 sigma = RS * transpose(RS);
    if (!(finite3(s) && finite3(sigma[0]) && finite3(sigma[1]) && finite3(sigma[2]))) {
        cull(i, CULL_NON_FINITE);
        return;
    }

    // EWA: T = J W. Pinhole: J evaluated at the clamped x/z, y/z (Inria); orthographic and
    // fisheye: the projection's own Jacobian at p (lib/camera.glsl).
    const float fx = params.focal.x, fy = params.focal.y;
    vec3 t0, t1;
    vec2 mean2d;
    const uint camera_model = params.modes.z;
    if (camera_model == CAMERA_PINHOLE) {
        const float lim_x = params.clip.y, lim_y = params.clip.z;
        const float tx = min(lim_x, max(-lim_x, p.x / p.z)) * p.z;
        const float ty = min(lim_y, max(-lim_y, p.y / p.z)) * p.z;
        const float zz = p.z * p.z;
        t0 = (fx / p.z) * params.w2c_row0.xyz + (-fx * tx / zz) * params.w2c_row2.xyz;
        t1 = (fy / p.z) * params.w2c_row1.xyz + (-fy * ty / zz) * params.w2c_row2.xyz;
        mean2d = vec2(fma(fx, p.x / p.z, params.focal.z), fma(fy, p.y / p.z, params.focal.w));
    } else if (camera_model == CAMERA_ORTHOGRAPHIC) {
        t0 = fx * params.w2c_row0.xyz;
        t1 = fy * params.w2c_row1.xyz;
        mean2d = vec2(fma(fx, p.x, params.focal.z), fma(fy, p.y, params.focal.w));
    } else {
        const FisheyeTerms ft = fisheye_terms(p, params.distortion, params.focal);
        if (!(ft.slope > 0.0)) {
            cull(i, CULL_OUTSIDE); // the distortion folds back: no valid projection
            return;
        }
        vec3 j0, j1;
        fisheye_jacobian(p, ft, params.focal.xy, j0, j1);
        t0 = j0.x * params.w2c_row0.xyz + j0.y * params.w2c_row1.xyz + j0.z * params.w2c_row2.xyz;
        t1 = j1.x * params.w2c_row0.xyz + j1.y * params.w2c_row1.xyz + j1.z * params.w2c_row2.xyz;
        mean2d = ft.uv;
    }
    // M = T R S (2x3): row r, column k = dot(t_r, RS column k).
    const vec3 m0 = vec3(dot(t0, RS[0]), dot(t0, RS[1]), dot(t0, RS[2]));
    const vec3 m1 = vec3(dot(t1, RS[0]), dot(t1, RS[1]), dot(t1, RS[2]));
    const float low_pass = params.clip.w;
    const float a0 = dot(m0, m0), c0 = dot(m1, m1);
    const float a = a0 + low_pass, b = dot(m0, m1), c = c0 + low_pass;
    // det(M M^T) by Cauchy-Binet: the squared 2x2 minors of M.
    const vec3 minors = vec3(m0.x * m1.y - m0.y * m1.x, m0.x * m1.z - m0.z * m1.x, m0.y * m1.z - m0.z * m1.y);
    const float det = dot(minors, minors) + low_pass * (a0 + c0) + low_pass * low_pass;
    if (!(finite3(vec3(a, b, c)) && finite1(det))) {
        cull(i, CULL_NON_FINITE);
        return;
    }
    if (det <= 0.0) {
        cull(i, CULL_DEGENERATE);
        return;
    }
    const vec3 conic = vec3(c / det, -b / det, a / det);
    if (!(finite3(conic) && finite2(mean2d))) {
        cull(i, CULL_NON_FINITE);
        return;
    }

    // Radius and Inria's getRect on integer-centred coordinates (mean2d - 0.5).
    const float mid = 0.5 * (a + c);
    const float half_diff = 0.5 * (a - c);
    const float disc = half_diff * half_diff + b * b; // = mid^2 - det
    const float lambda_max = mid + sqrt(max(0.1, disc));
    const float radius = ceil(3.0 * sqrt(lambda_max));
    if (!(finite1(mid) && finite1(disc) && finite1(lambda_max) && finite1(radius))) {
        cull(i, CULL_NON_FINITE);
        return;
    }
    const uvec4 rect = tile_rect(mean2d, radius, vec2(params.image.zw));
    const uint touched = tile_count(rect);
    if (touched == 0u) {
        cull(i, CULL_OUTSIDE);
        return;
    }

    float opacity = sigmoid(logit) * filter_factor;
    if (params.modes.x != 0u) {
        // det(M M^T) >= 0 exactly as a sum of squares; det >= it, so the ratio is in [0, 1].
        opacity *= sqrt(dot(minors, minors) / det);
    }

    depths[i] = p.z;
    means2d[i] = mean2d;
    conic_opacity[i] = vec4(conic, opacity);
    radii[i] = radius_u32(radius);
    tile_rects[i] = rect;
    tiles_touched[i] = touched;
    cull_reasons[i] = CULL_NONE;
    // Sub-ulp position of the exact depth around the rounded one (z > near > 0).
    depth_keys_lo[i] = depth_key_lo(p.z, z_residual);
}
