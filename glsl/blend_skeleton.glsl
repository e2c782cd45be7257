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
//   BLEND_HALF(l)        (only where the pass sets LISTS) the half extents (x, y) in pixels of
//                        a box around staged splat l outside which it cannot reach alpha 1/255
//                        (conservative; +inf where no such bound is known)
//
// Slot lists (LISTS = 1, the CPU shape: few invocations with many pixels each): pixel slot k of
// every invocation together covers tile pixels [k wg, (k + 1) wg), a row segment or a few rows.
// After staging, invocation k % wg writes the batch positions of the splats whose BLEND_HALF box
// touches slot k's pixel centres (in order, one byte each) into s_lists, and each pixel then
// walks only its slot's list. A splat left out could only have been skipped (alpha < 1/255),
// so every pixel blends the same splats in the same order and the image is the same bit for bit
// as without lists; on lavapipe, where a branch costs both sides, the walk length is what is
// saved (most splats of a tile touch a few rows of it). One more barrier per batch.
// Macros, not functions, so the per-pixel arrays stay function-local (and blend.comp's SPIR-V is
// what it was before the split).
#ifndef VKSPLAT_BLEND_SKELETON_GLSL
#define VKSPLAT_BLEND_SKELETON_GLSL

layout(constant_id = 4) const uint LISTS = 0;
// LISTS ? PIXELS * BATCH / 4 : 1 words (four byte-sized batch positions each), LISTS ? BATCH : 1.
layout(constant_id = 5) const uint LIST_WORDS = 1;
layout(constant_id = 6) const uint HALF_SIZE = 1;

shared uint s_done[2];
shared uint s_lists[LIST_WORDS];
shared uint s_list_len[LISTS != 0u ? PIXELS : 1u];
shared vec2 s_half[HALF_SIZE];

void main() {
    const uint wg = gl_WorkGroupSize.x;
    const uint lid = gl_LocalInvocationID.x;
    const uint width = params.image.x, height = params.image.y;
    const uvec2 tile_xy = gl_WorkGroupID.xy;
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
    for (uint k = 0; k < PIXELS; ++k) {
        const uint p = lid + k * wg;
        const uvec2 px = tile_xy * TILE + uvec2(p % TILE, p / TILE);
        inside[k] = p < TILE_PIXELS && px.x < width && px.y < height;
        done[k] = !inside[k];
        thread_done = thread_done && done[k];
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
                if (LISTS != 0u) s_half[l] = BLEND_HALF(l);
#endif
            }
        }
        barrier();
        if (s_done[r & 1u] == wg) break; // every pixel of the tile is done (uniform)
        if (lid == 0) s_done[(r + 1u) & 1u] = 0u;

        const uint count = min(BATCH, end - base);
#ifdef BLEND_HALF
        if (LISTS != 0u) {
            // This invocation's slots: the batch positions whose box touches the slot's
            // pixel centres (bounding box of tile pixels [k wg, (k + 1) wg) clipped to the tile).
            for (uint k = lid; k < PIXELS; k += wg) {
                const uint p0 = k * wg, p1 = min(p0 + wg, TILE_PIXELS) - 1u;
                const uint r0 = p0 / TILE, r1 = p1 / TILE;
                const uint c0 = r0 == r1 ? p0 % TILE : 0u, c1 = r0 == r1 ? p1 % TILE : TILE - 1u;
                const vec2 lo = vec2(tile_xy * TILE + uvec2(c0, r0)) + 0.5;
                const vec2 hi = vec2(tile_xy * TILE + uvec2(c1, r1)) + 0.5;
                uint n = 0u, word = 0u;
                for (uint j = 0; j < count; ++j) {
                    const vec2 xy = s_xy[j], h = s_half[j];
                    // Written as "not outside", so a NaN anywhere keeps the splat.
                    if (xy.x + h.x < lo.x || xy.x - h.x > hi.x || xy.y + h.y < lo.y || xy.y - h.y > hi.y) continue;
                    word |= j << (8u * (n & 3u));
                    if ((n & 3u) == 3u) {
                        s_lists[k * (BATCH / 4u) + n / 4u] = word;
                        word = 0u;
                    }
                    ++n;
                }
                if ((n & 3u) != 0u) s_lists[k * (BATCH / 4u) + n / 4u] = word;
                s_list_len[k] = n;
            }
            barrier();
            for (uint k = 0; k < PIXELS; ++k) {
                if (done[k]) continue;
                const uint len = s_list_len[k];
                for (uint i = 0; i < len && !done[k]; ++i) {
                    const uint j = (s_lists[k * (BATCH / 4u) + i / 4u] >> (8u * (i & 3u))) & 0xffu;
                    BLEND_LOAD(j)
                    BLEND_PIXEL(j, k)
                }
            }
            thread_done = true;
            for (uint k = 0; k < PIXELS; ++k) thread_done = thread_done && done[k];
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
        for (uint c = 0; c < CHANNELS; ++c) {
            const float bg = c < 3u ? params.background[c] : 0.0;
            out_color[idx * CHANNELS + c] = acc[k * CHANNELS + c] + T[k] * bg;
        }
        out_alpha[idx] = 1.0 - T[k];
        BLEND_WRITE(k, idx)
        out_n_contrib[idx] = last[k];
        out_final_t[idx] = T[k];
    }
}

#endif
