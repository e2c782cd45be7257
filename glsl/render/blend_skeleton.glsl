// blend_skeleton.glsl: the per-tile compositing loop shared by blend.comp (3DGS) and
// blend_2dgs.comp (2DGS surfels): tile range lookup, per-invocation pixel setup, BATCH-sized
// shared-memory staging, the ballot-counted whole-tile early exit, front-to-back iteration over
// the batch, the common outputs (colour, alpha, n_contrib, final T). Why it is shaped so is in
// blend.comp's header. Only the splat evaluation and the extra per-pixel state differ; the
// including pass declares its bindings, shared arrays and these macros before the #include:
//   BLEND_STATE          declarations of its extra per-pixel arrays (sized PIXELS)
//   BLEND_INIT(k)        their initial values for pixel slot k
//   BLEND_STAGE(l, g)    copy splat g's data into shared slot l
//   BLEND_LOAD(j)        read shared slot j into locals (once per splat, for all pixel slots)
//   BLEND_PIXEL(j, k)    blend splat j into pixel slot k (not done): `continue` to skip it
//                        (clearing thread_done while the pixel is still active), set done[k]
//                        to stop before it, else accumulate and update T[k], last[k]
//   BLEND_WRITE(k, idx)  the extra outputs of pixel slot k at pixel index idx
//   BLEND_WRITE_ALL(k, idx) (optional) replaces every output write of pixel slot k (the feature
//                        passes write only their channels)
//   TILE_ROW_OFFSET      (optional) the first tile row of a dispatch over a band of rows
//   BLEND_HALF(l)        (optional; used where the pass sets BOUNDS) the half extents (x, y) in
//                        pixels of a box around staged splat l outside which it cannot reach
//                        alpha 1/255 (alpha_bound.glsl; +inf or NaN where no bound is known)
//
// Slot walks (BOUNDS = 1, the CPU shape: few invocations with many pixels each): pixel slot k of
// every invocation together covers tile pixels [k wg, (k + 1) wg), a row segment or a few rows.
// At staging each splat gets the slots that hold a pixel of its BLEND_HALF box (alpha_slots), and
// each splat blends only those (a uniform test per slot, slot_in_walk: a loop of constant bounds,
// unrolled, so it spends none of lavapipe's 65,535 loop passes per invocation; a stepped walk did,
// and cut dense tiles short). A pixel left out could only have skipped it
// (alpha < 1/255), so every pixel blends the same splats in the same order and the image is the
// same bit for bit as without; on lavapipe, where a divergent branch costs both sides, the
// uniformly skipped evaluations are what is saved (most splats of a tile touch a few rows of
// it). Each invocation counts its pixels still active for the early exit.
// Macros, not functions, so the per-pixel arrays stay function-local (and blend.comp's SPIR-V is
// what it was before the split).
#ifndef VKSPLAT_BLEND_SKELETON_GLSL
#define VKSPLAT_BLEND_SKELETON_GLSL

layout(constant_id = SPEC_BOUNDS) const uint BOUNDS = 0;
// BOUNDS: pixel slots per tile row where a slot is a row segment (wg < 16 dividing 16), else 1.
layout(constant_id = SPEC_SPR) const uint SPR = 1;

shared uint s_done[2];
#ifdef BLEND_HALF
shared uint s_slots[BATCH]; // BOUNDS: the splat's slots (alpha_slots)
#endif

void main() {
    const uint wg = gl_WorkGroupSize.x;
    const uint lid = gl_LocalInvocationID.x;
    const uint width = params.image.x, height = params.image.y;
#ifdef TILE_ROW_OFFSET
    const uvec2 tile_xy = gl_WorkGroupID.xy + uvec2(0u, TILE_ROW_OFFSET); // a band of tile rows
#else
    const uvec2 tile_xy = gl_WorkGroupID.xy;
#endif
    const uint tile = tile_xy.y * params.image.z + tile_xy.x;
    const uint start = tile_ranges[2 * tile];
    const uint end = max(start, tile_ranges[2 * tile + 1]);

    vec2 centre[PIXELS];
    bool inside[PIXELS];
    bool done[PIXELS];
    float T[PIXELS];
    float acc[PIXELS * CHANNELS];
    BLEND_STATE
    uint last[PIXELS];
    bool thread_done = true;
    uint n_active = 0u; // pixels not done (BOUNDS)
    for (uint k = 0; k < PIXELS; ++k) {
        const uint p = lid + k * wg;
        const uvec2 px = tile_xy * TILE + uvec2(p % TILE, p / TILE);
        inside[k] = p < TILE_PIXELS && px.x < width && px.y < height;
        done[k] = !inside[k];
        thread_done = thread_done && done[k];
        n_active += done[k] ? 0u : 1u;
        centre[k] = vec2(px) + 0.5;
        T[k] = 1.0;
        for (uint c = 0; c < CHANNELS; ++c) acc[k * CHANNELS + c] = 0.0;
        BLEND_INIT(k)
        last[k] = 0u;
    }
    if (lid == 0) {
        s_done[0] = 0u;
        s_done[1] = 0u;
    }
    barrier();

    const uint rounds = (end - start + BATCH - 1) / BATCH;
    for (uint r = 0; r < rounds; ++r) {
        const uint finished = subgroupBallotBitCount(subgroupBallot(thread_done));
        if (subgroupElect() && finished != 0u) atomicAdd(s_done[r & 1u], finished);
        const uint base = start + r * BATCH;
        for (uint l = lid; l < BATCH; l += wg) {
            if (base + l < end) {
                const uint g = isect_gaussian_ids[base + l];
                BLEND_STAGE(l, g)
#ifdef BLEND_HALF
                if (BOUNDS != 0u) s_slots[l] = alpha_slots(s_xy[l], BLEND_HALF(l), vec2(tile_xy * TILE), wg, SPR, PIXELS);
#endif
            }
        }
        barrier();
        if (s_done[r & 1u] == wg) break; // every pixel of the tile is done (uniform)
        if (lid == 0) s_done[(r + 1u) & 1u] = 0u;

        const uint count = min(BATCH, end - base);
#ifdef BLEND_HALF
        if (BOUNDS != 0u) {
            for (uint j = 0; j < count && n_active != 0u; ++j) {
                BLEND_LOAD(j)
                const uint slots = s_slots[j];
                for (uint k = 0; k < PIXELS; ++k) {
                    if (!slot_in_walk(k, slots, SPR) || done[k]) continue;
                    // The pixel step's `continue`s leave the do-while, then the count follows.
                    do {
                        BLEND_PIXEL(j, k)
                    } while (false);
                    if (done[k]) --n_active;
                }
            }
            thread_done = n_active == 0u;
        } else
#endif
        for (uint j = 0; j < count && !thread_done; ++j) {
            BLEND_LOAD(j)
            thread_done = true;
            for (uint k = 0; k < PIXELS; ++k) {
                if (done[k]) continue;
                BLEND_PIXEL(j, k)
            }
        }
        barrier();
    }

    for (uint k = 0; k < PIXELS; ++k) {
        if (!inside[k]) continue;
        const uint p = lid + k * wg;
        const uvec2 px = tile_xy * TILE + uvec2(p % TILE, p / TILE);
        const uint idx = px.y * width + px.x;
#ifdef BLEND_WRITE_ALL
        BLEND_WRITE_ALL(k, idx)
#else
        for (uint c = 0; c < CHANNELS; ++c) {
            const float bg = c < 3u ? params.background[c] : 0.0;
            out_color[idx * CHANNELS + c] = acc[k * CHANNELS + c] + T[k] * bg;
        }
        out_alpha[idx] = 1.0 - T[k];
        BLEND_WRITE(k, idx)
        out_n_contrib[idx] = last[k];
        out_final_t[idx] = T[k];
#endif
    }
}

#endif
