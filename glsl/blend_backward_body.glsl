// blend_backward_body.glsl: the body of the blend backward pass, shared by
// blend_backward.comp (float atomics), blend_backward_cas.comp (compare-and-swap loop, and the
// deterministic mode). See blend_backward.comp for what it reads and writes.
//
// Shape: one workgroup per 16x16 tile, as the forward; every invocation owns PIXELS pixels.
// The tile's run is walked back to front, in shared-memory batches of BATCH Gaussians (one
// barrier after staging, one before restaging), starting at the tile's largest n_contrib
// (subgroupMax, then one shared atomicMax per subgroup). Inside a batch the Gaussian index j
// is uniform across the workgroup, so every lane works on the same Gaussian at the same time:
// each lane sums its pixels' contributions, subgroupAdd reduces them, and one elected lane per
// subgroup adds the KG sums to grad2d with KG global atomics (float atomics or a CAS loop: a
// lock-free retry that always lets some invocation progress, not a spin-wait on another
// invocation). A subgroup where no lane touches the Gaussian skips the atomics (subgroupAny).
// DETERMINISTIC: instead of atomics, each subgroup writes its sums to s_part[j][subgroup]; after
// the batch one barrier, then the workgroup sums the subgroup rows in subgroup order and writes
// isect_partials[intersection][KG] (no atomics anywhere; backward_reduce sums them per
// Gaussian in intersection order). subgroupAdd itself is a fixed reduction tree on a given
// device and subgroup size.
//
// Per pixel, back to front over the Gaussians it blended (list position < n_contrib, not
// skipped: the forward's power > 0 / alpha < 1/255 tests are recomputed with the same f32
// expressions), with T recovered from the saved final T by T_i = T_{i+1} / (1 - alpha_i)
// (Inria's renderCUDA backward). Channels: the CHANNELS colours, the depth z and a constant 1
// (the weight sum W = sum w = 1 - T_final). The forward's depth is the normalised
// D = sum(w z) / W; it is differentiated exactly, relative to a per-pixel reference depth z_r
// (that of the pixel's last contributor): D = z_r + S / W with S = sum w (z - z_r), so
// dL/dS = gD / W on the channel z - z_r and dL/dW = -gD S / W^2 on the channel 1 (a given
// dL/d(alpha output) adds to dL/dW). S and W come from a first back-to-front pass over the
// pixel's Gaussians (run only when a depth gradient is given): computing z - D from the
// forward's rounded D instead leaves an ulp of D that the 1 / W factor blows up where W is
// small (faint pixels), while S is exactly 0 where one Gaussian covers the pixel. Then
//   dL/dc_i   = alpha_i T_i g_c,   dL/dz_i = alpha_i T_i gD / W,
//   dL/dalpha = T_i sum_ch (f_i,ch - acc_ch) g_ch - T_final / (1 - alpha_i) sum_c bg_c g_c,
// where acc_ch is the blend of what lies behind i. alpha = min(0.99, o G) is differentiated as
// o G (Inria), skipped Gaussians contribute nothing. mean2d gradients are in pixels (d = mean2d
// - pixel centre), conic gradients are w.r.t. the scalars (a, b, c) of power = -0.5 (a dx^2 +
// c dy^2) - b dx dy, and absgrad sums |dL/dmean2d| per pixel and component.
#extension GL_KHR_shader_subgroup_basic : require
#extension GL_KHR_shader_subgroup_arithmetic : require
#extension GL_KHR_shader_subgroup_vote : require
#include "common.glsl"
#include "render_params.glsl"

layout(local_size_x_id = 0) in;
layout(constant_id = 1) const uint PIXELS = 1;
layout(constant_id = 2) const uint BATCH = 256;
layout(constant_id = 3) const uint DETERMINISTIC = 0;
// DETERMINISTIC ? BATCH * (most subgroups per workgroup) * KG : 1 floats.
layout(constant_id = 4) const uint PART_SIZE = 1;

// Per-Gaussian gradient record (grad2d / isect_partials rows): mean2d.xy, conic a b c,
// opacity, colour rgb, depth, absgrad.xy.
const uint KG = 12u;
const uint CHANNELS = 3u;
const uint CH = CHANNELS + 2u; // colours, depth, weight

layout(std430, set = 0, binding = 0) readonly buffer Params { FrameParams params; };
layout(std430, set = 0, binding = 1) readonly buffer TileRanges { uint tile_ranges[]; };
layout(std430, set = 0, binding = 2) readonly buffer IsectGaussianIds { uint isect_gaussian_ids[]; };
layout(std430, set = 0, binding = 3) readonly buffer Means2d { vec2 means2d[]; };
layout(std430, set = 0, binding = 4) readonly buffer ConicOpacity { vec4 conic_opacity[]; };
layout(std430, set = 0, binding = 5) readonly buffer Depths { float depths[]; };
layout(std430, set = 0, binding = 6) readonly buffer Features { float features[]; };
layout(std430, set = 0, binding = 7) readonly buffer NContrib { uint n_contrib[]; };
layout(std430, set = 0, binding = 8) readonly buffer FinalT { float final_t[]; };
layout(std430, set = 0, binding = 9) readonly buffer GradRgb { float grad_rgb[]; };
layout(std430, set = 0, binding = 10) readonly buffer GradDepth { float grad_depth[]; };
layout(std430, set = 0, binding = 11) readonly buffer GradAlpha { float grad_alpha[]; };
#ifdef ATOMIC_FLOAT
layout(std430, set = 0, binding = 12) buffer Grad2d { float grad2d[]; };
#else
layout(std430, set = 0, binding = 12) buffer Grad2d { uint grad2d[]; };
#endif
layout(std430, set = 0, binding = 13) writeonly buffer IsectPartials { float isect_partials[]; };
layout(push_constant) uniform Push {
    uint flags; // bit 0: grad_depth given, bit 1: grad_alpha given
} pc;

const float ALPHA_MAX = 0.99;
const float ALPHA_MIN = 1.0 / 255.0;
const uint TILE_PIXELS = TILE * TILE;

shared vec2 s_xy[BATCH];
shared vec4 s_conic_opacity[BATCH];
shared float s_feat[BATCH * (CHANNELS + 1u)]; // colours, depth
shared float s_part[PART_SIZE];
shared uint s_max_last;

void add_grad(uint idx, float v) {
#ifdef ATOMIC_FLOAT
    atomicAdd(grad2d[idx], v);
#else
    uint old = grad2d[idx];
    for (;;) {
        const uint assumed = old;
        old = atomicCompSwap(grad2d[idx], assumed, floatBitsToUint(uintBitsToFloat(assumed) + v));
        if (old == assumed) break;
    }
#endif
}

void main() {
    const uint wg = gl_WorkGroupSize.x;
    const uint lid = gl_LocalInvocationID.x;
    const uint width = params.image.x, height = params.image.y;
    const uvec2 tile_xy = gl_WorkGroupID.xy;
    const uint tile = tile_xy.y * params.image.z + tile_xy.x;
    const uint start = tile_ranges[2 * tile];
    const bool has_depth = (pc.flags & 1u) != 0u;
    const bool has_alpha = (pc.flags & 2u) != 0u;
    const vec3 bg = params.background.xyz;

    vec2 centre[PIXELS];
    uint last[PIXELS];
    float T[PIXELS];
    float T_final[PIXELS];
    float g[PIXELS * CH];   // per-channel gradient of the pixel
    float acc[PIXELS * CH]; // blend of what lies behind the current Gaussian
    float prev_f[PIXELS * CH];
    float prev_alpha[PIXELS];
    float bg_dot[PIXELS];
    float g_depth[PIXELS];
    float z_ref[PIXELS];
    float s_rel[PIXELS]; // sum w (z - z_ref), first pass
    float w_sum[PIXELS]; // sum w, first pass
    bool have_ref[PIXELS];
    uint my_max = 0u;
    for (uint k = 0; k < PIXELS; ++k) {
        const uint p = lid + k * wg;
        const uvec2 px = tile_xy * TILE + uvec2(p % TILE, p / TILE);
        const bool inside = p < TILE_PIXELS && px.x < width && px.y < height;
        const uint idx = px.y * width + px.x;
        centre[k] = vec2(px) + 0.5;
        last[k] = inside ? n_contrib[idx] : 0u;
        T_final[k] = inside ? final_t[idx] : 1.0;
        T[k] = T_final[k];
        prev_alpha[k] = 0.0;
        bg_dot[k] = 0.0;
        g_depth[k] = 0.0;
        z_ref[k] = 0.0;
        s_rel[k] = 0.0;
        w_sum[k] = 0.0;
        have_ref[k] = false;
        for (uint c = 0; c < CH; ++c) {
            g[k * CH + c] = 0.0;
            acc[k * CH + c] = 0.0;
            prev_f[k * CH + c] = 0.0;
        }
        if (last[k] == 0u) continue;
        for (uint c = 0; c < CHANNELS; ++c) {
            g[k * CH + c] = grad_rgb[idx * CHANNELS + c];
            bg_dot[k] += bg[c] * g[k * CH + c];
        }
        if (has_depth) g_depth[k] = grad_depth[idx];
        if (has_alpha) g[k * CH + CHANNELS + 1u] = grad_alpha[idx];
        my_max = max(my_max, last[k]);
    }
    if (lid == 0) s_max_last = 0u;
    barrier();
    const uint sg_max = subgroupMax(my_max);
    if (subgroupElect()) atomicMax(s_max_last, sg_max);
    barrier();
    const uint max_last = s_max_last; // uniform

    const uint rounds = (max_last + BATCH - 1) / BATCH;
    // Pass 0 (only with a depth gradient): S and W per pixel. Pass 1: the gradients.
    for (uint pass = has_depth ? 0u : 1u; pass < 2u; ++pass) {
    if (pass == 1u && has_depth) {
        for (uint k = 0; k < PIXELS; ++k) {
            T[k] = T_final[k];
            if (w_sum[k] > 0.0) {
                g[k * CH + CHANNELS] = g_depth[k] / w_sum[k];
                g[k * CH + CHANNELS + 1u] -= g_depth[k] * (s_rel[k] / w_sum[k]) / w_sum[k];
            }
        }
    }
    for (uint rr = rounds; rr > 0u; --rr) {
        const uint r = rr - 1u;
        const uint base = start + r * BATCH;
        const uint count = min(BATCH, max_last - r * BATCH);
        for (uint l = lid; l < count; l += wg) {
            const uint gid = isect_gaussian_ids[base + l];
            s_xy[l] = means2d[gid];
            s_conic_opacity[l] = conic_opacity[gid];
            for (uint c = 0; c < CHANNELS; ++c) s_feat[l * (CHANNELS + 1u) + c] = features[gid * CHANNELS + c];
            s_feat[l * (CHANNELS + 1u) + CHANNELS] = depths[gid];
        }
        barrier();
        for (uint jj = count; jj > 0u; --jj) {
            const uint j = jj - 1u;
            const uint position = r * BATCH + j; // 0-based position in the tile's list
            const vec2 xy = s_xy[j];
            const vec4 co = s_conic_opacity[j];
            float f[CH];
            for (uint c = 0; c <= CHANNELS; ++c) f[c] = s_feat[j * (CHANNELS + 1u) + c];
            f[CH - 1u] = 1.0;
            float sums[KG];
            for (uint q = 0; q < KG; ++q) sums[q] = 0.0;
            bool touched = false;
            for (uint k = 0; k < PIXELS; ++k) {
                if (position >= last[k]) continue;
                const vec2 d = xy - centre[k];
                const float power = -0.5 * (co.x * d.x * d.x + co.z * d.y * d.y) - co.y * d.x * d.y;
                if (power > 0.0) continue;
                const float G = exp(power);
                const float alpha = min(ALPHA_MAX, co.w * G);
                if (alpha < ALPHA_MIN) continue;
                touched = true;
                T[k] = T[k] / (1.0 - alpha);
                const float w = alpha * T[k];
                if (pass == 0u) {
                    if (!have_ref[k]) z_ref[k] = f[CHANNELS];
                    have_ref[k] = true;
                    s_rel[k] += w * (f[CHANNELS] - z_ref[k]);
                    w_sum[k] += w;
                    continue;
                }
                float dl_dalpha = 0.0;
                for (uint c = 0; c < CH; ++c) {
                    const uint o = k * CH + c;
                    const float fc = c == CHANNELS ? f[c] - z_ref[k] : f[c];
                    acc[o] = prev_alpha[k] * prev_f[o] + (1.0 - prev_alpha[k]) * acc[o];
                    prev_f[o] = fc;
                    dl_dalpha += (fc - acc[o]) * g[o];
                }
                dl_dalpha *= T[k];
                dl_dalpha -= T_final[k] / (1.0 - alpha) * bg_dot[k];
                prev_alpha[k] = alpha;
                for (uint c = 0; c < CHANNELS; ++c) sums[6u + c] += w * g[k * CH + c];
                sums[9] += w * g[k * CH + CHANNELS];
                const float dl_dg = co.w * dl_dalpha;
                const float gdx = G * d.x, gdy = G * d.y;
                const float gmx = dl_dg * (-gdx * co.x - gdy * co.y);
                const float gmy = dl_dg * (-gdy * co.z - gdx * co.y);
                sums[0] += gmx;
                sums[1] += gmy;
                sums[2] += -0.5 * gdx * d.x * dl_dg;
                sums[3] += -gdx * d.y * dl_dg;
                sums[4] += -0.5 * gdy * d.y * dl_dg;
                sums[5] += G * dl_dalpha;
                sums[10] += abs(gmx);
                sums[11] += abs(gmy);
            }
            if (pass == 0u) {
                // S and W only.
            } else if (DETERMINISTIC != 0u) {
                // Every subgroup writes its row (zeros if untouched): the fixed-order sum below
                // reads all of them.
                for (uint q = 0; q < KG; ++q) {
                    const float s = subgroupAdd(sums[q]);
                    if (subgroupElect()) s_part[(j * gl_NumSubgroups + gl_SubgroupID) * KG + q] = s;
                }
            } else if (subgroupAny(touched)) {
                const uint gid = isect_gaussian_ids[base + j];
                for (uint q = 0; q < KG; ++q) {
                    const float s = subgroupAdd(sums[q]);
                    if (subgroupElect() && s != 0.0) add_grad(gid * KG + q, s);
                }
            }
        }
        if (DETERMINISTIC != 0u && pass == 1u) {
            barrier();
            for (uint l = lid; l < count * KG; l += wg) {
                const uint j = l / KG, q = l % KG;
                float s = 0.0;
                for (uint sg = 0; sg < gl_NumSubgroups; ++sg) s += s_part[(j * gl_NumSubgroups + sg) * KG + q];
                isect_partials[(base + j) * KG + q] = s;
            }
        }
        barrier();
    }
    }
}
