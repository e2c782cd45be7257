#version 460
// project_2dgs: the geometric half of 2DGS (surfel) preprocessing, one invocation per surfel
// (diff-surfel-rasterization's compute_transmat + compute_aabb; reference::render2dgs).
// Reads  params, means[3N], log_scales[3N] (only the first two of each surfel: the tangent
//        scales; the third is ignored), quats[4N], opacity_logits[N] (raw SoA, as 3DGS).
// Writes the per-Gaussian buffers the 3DGS path shares, with the same meaning where they have
//        one: depths[N] (centre camera z, the sort key), means2d[2N] (centre of the 3 sigma
//        bounding box: the low-pass centre), radii[N], tile_rects[4N], tiles_touched[N],
//        cull_reasons[N], depth_keys_lo[N] (sub-ulp depth bits, as project.comp);
//        conic_opacity[4N] holds NORMAL_opacity for surfels: the camera-frame unit normal
//        R[:,2], flipped to face the camera, and sigmoid(opacity); and transforms[9N]: the rows
//        Tu, Tv, Tw of the ray-splat transform M = K [t_u | t_v | p_view] (t_u, t_v the
//        camera-space tangents scaled by s_u, s_v), so the homogeneous pixel of local (u, v) is
//        M (u, v, 1) and Tw . (u, v, 1) is its camera depth. A culled surfel gets zeros.
// Orthographic cameras (params.modes.z): Tu = (fx t_u.x, fx t_v.x, fx p.x + cx), Tv likewise,
// Tw the depth row (t_u.z, t_v.z, p.z) alone and M's homogeneous row (0, 0, 1), which the box
// uses (then centre = (Tu.z, Tv.z), half extent^2 = 9 |Tu.xy|^2, no cancellation); the facing
// test uses the view axis. Fisheye cameras are refused on the host.
// Culls: non-finite input or intermediate, centre z <= near, exactly edge-on (n . p = 0), a
// degenerate box (d = 0), an empty tile rectangle.
// Numerics: the centre is the compensated dot product of project.comp (same depth keys, same
// tie order as the 3DGS path). The box's squared half extent c^2 - q/d cancels badly in f32 off
// the optical axis; it is evaluated in the algebraically identical form
// 9 [(a_x b_z - a_z b_x)^2 + (a_y b_z - a_z b_y)^2 - 9 (a_x b_y - a_y b_x)^2] / d^2 with a = Tu
// (or Tv), b = Tw (Lagrange's identity), from 2x2 minors that lose no digits.
// No shared memory, no subgroup operations.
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
WIDE_REF(writeonly, NormalOpacity, vec4)
#define normal_opacity WIDE_AT(NormalOpacity, 7)
#else
layout(std430, set = 0, binding = 7) writeonly buffer NormalOpacity { vec4 normal_opacity[]; };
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
#ifdef WIDE
WIDE_REF(writeonly, Transforms, float)
#define transforms WIDE_AT(Transforms, 13)
#else
layout(std430, set = 0, binding = 13) writeonly buffer Transforms { float transforms[]; };
#endif

const float CUTOFF_SQ = 9.0;          // 3 sigma
const float EXTENT_SQ_MIN = 1e-4;
const float FILTER_RADIUS = 2.1213203; // 3 sqrt(1/2): 3 sigma of the low-pass 2 |d|^2

void cull(uint i, uint reason) {
    depths[i] = 0.0;
    means2d[i] = vec2(0.0);
    normal_opacity[i] = vec4(0.0);
    radii[i] = 0u;
    tile_rects[i] = uvec4(0u);
    tiles_touched[i] = 0u;
    cull_reasons[i] = reason;
    depth_keys_lo[i] = 0u;
    for (uint k = 0; k < 9; ++k) transforms[9 * i + k] = 0.0;
}

// Squared half extent of the box along one axis for transform row a (Tu or Tv), Tw = b.
float half_extent_sq(vec3 a, vec3 b, float d) {
    const float m_xz = a.x * b.z - a.z * b.x;
    const float m_yz = a.y * b.z - a.z * b.y;
    const float m_xy = a.x * b.y - a.y * b.x;
    return CUTOFF_SQ * ((m_xz * m_xz + m_yz * m_yz) - CUTOFF_SQ * (m_xy * m_xy)) / (d * d);
}

void main() {
    const uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= params.counts.x) return;

    const vec3 mean = vec3(means[3 * i], means[3 * i + 1], means[3 * i + 2]);
    const vec2 log_scale = vec2(log_scales[3 * i], log_scales[3 * i + 1]);
    const vec4 q_raw = vec4(quats[4 * i], quats[4 * i + 1], quats[4 * i + 2], quats[4 * i + 3]);
    const float logit = opacity_logits[i];
    if (!(finite3(mean) && finite2(log_scale) && finite4(q_raw) && finite1(logit))) {
        cull(i, CULL_NON_FINITE);
        return;
    }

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

    const float q_max = quat_max_abs(q_raw);
    if (!(q_max > 0.0)) {
        cull(i, CULL_NON_FINITE);
        return;
    }
    const vec4 q = normalize(q_raw / q_max);
    const mat3 R = rotation_from_unit_quat(q);
    const vec2 s = exp(log_scale);
    const mat3 W = camera_rotation(params.w2c_row0, params.w2c_row1, params.w2c_row2);
    const vec3 t_u = (W * R[0]) * s.x;
    const vec3 t_v = (W * R[1]) * s.y;
    const vec3 n = W * R[2];
    if (!(finite2(s) && finite3(t_u) && finite3(t_v))) {
        cull(i, CULL_NON_FINITE);
        return;
    }
    const float fx = params.focal.x, fy = params.focal.y, cx = params.focal.z, cy = params.focal.w;
    const bool orthographic = params.modes.z == CAMERA_ORTHOGRAPHIC;
    vec3 Tu, Tv;
    if (orthographic) {
        Tu = vec3(fx * t_u.x, fx * t_v.x, fma(fx, p.x, cx));
        Tv = vec3(fy * t_u.y, fy * t_v.y, fma(fy, p.y, cy));
    } else {
        Tu = vec3(fx * t_u.x + cx * t_u.z, fx * t_v.x + cx * t_v.z, fx * p.x + cx * p.z);
        Tv = vec3(fy * t_u.y + cy * t_u.z, fy * t_v.y + cy * t_v.z, fy * p.y + cy * p.z);
    }
    const vec3 Tw = vec3(t_u.z, t_v.z, p.z);
    // M's homogeneous row (w = z for a pinhole, 1 for an orthographic camera).
    const vec3 Th = orthographic ? vec3(0.0, 0.0, 1.0) : Tw;
    if (!(finite3(Tu) && finite3(Tv) && finite3(Tw))) {
        cull(i, CULL_NON_FINITE);
        return;
    }

    // Normal facing the camera.
    const float cosine = orthographic ? -n.z : -dot(p, n);
    if (cosine == 0.0) {
        cull(i, CULL_DEGENERATE);
        return;
    }
    const vec3 normal = cosine > 0.0 ? n : -n;

    // 3 sigma bounding box (compute_aabb).
    const float d = CUTOFF_SQ * (Th.x * Th.x + Th.y * Th.y) - Th.z * Th.z;
    if (d == 0.0) {
        cull(i, CULL_DEGENERATE);
        return;
    }
    const vec2 centre = vec2(CUTOFF_SQ * (Tu.x * Th.x + Tu.y * Th.y) - Tu.z * Th.z,
                             CUTOFF_SQ * (Tv.x * Th.x + Tv.y * Th.y) - Tv.z * Th.z) / d;
    const vec2 extent = sqrt(max(vec2(EXTENT_SQ_MIN), vec2(half_extent_sq(Tu, Th, d), half_extent_sq(Tv, Th, d))));
    const float radius = ceil(max(max(extent.x, extent.y), FILTER_RADIUS));
    if (!(finite1(d) && finite2(centre) && finite2(extent) && finite1(radius))) {
        cull(i, CULL_NON_FINITE);
        return;
    }
    const uvec4 rect = tile_rect(centre, radius, vec2(params.image.zw));
    const uint touched = tile_count(rect);
    if (touched == 0u) {
        cull(i, CULL_OUTSIDE);
        return;
    }

    depths[i] = p.z;
    means2d[i] = centre;
    normal_opacity[i] = vec4(normal, sigmoid(logit));
    radii[i] = radius_u32(radius);
    tile_rects[i] = rect;
    tiles_touched[i] = touched;
    cull_reasons[i] = CULL_NONE;
    depth_keys_lo[i] = depth_key_lo(p.z, z_residual);
    const float T[9] = float[9](Tu.x, Tu.y, Tu.z, Tv.x, Tv.y, Tv.z, Tw.x, Tw.y, Tw.z);
    for (uint k = 0; k < 9; ++k) transforms[9 * i + k] = T[k];
}
