// render/contributor_pass.glsl: what the contributor passes (contributors.comp,
// contributors_2dgs.comp) add to their splat kind's blend: per pixel, the ids and blend weights
// of its first max_contrib contributing splats in blend order (GeoNVS's top-K contributor maps,
// `max_contrib_per_pixel`). The including blend declares bindings 0 .. CONTRIB_BINDING - 1 (its
// splat data) and defines CONTRIB_BINDING.
// Reads  the frame's sorted intersections and projected splats (as the colour blend).
// Writes out_contrib_ids[P_band * max_contrib] (splat index; the host's 0xFFFFFFFF stays past
//        the last contributor) and out_contrib_weights[P_band * max_contrib] (w = alpha T; 0
//        stays there) for
//        the band of tile rows [tile_row_offset, tile_row_offset + dispatched rows): pixel
//        (x, y) of the band at ((y - 16 tile_row_offset) width + x) max_contrib. Bands keep
//        each output within the device's storage-buffer range (K = 256 at 640x480 is 315 MB).
// The walk is the colour blend's (same evaluation, thresholds, early stop and alpha boxes), so
// the weights are the colour's; a pixel stops walking once it has max_contrib contributors. The
// blend's colour accumulation runs on one zero channel (CHANNELS = 1), unused.
#ifndef VKSPLAT_CONTRIBUTOR_PASS_GLSL
#define VKSPLAT_CONTRIBUTOR_PASS_GLSL

layout(std430, set = 0, binding = CONTRIB_BINDING) writeonly buffer OutContribIds { uint out_contrib_ids[]; };
layout(std430, set = 0, binding = CONTRIB_BINDING + 1) writeonly buffer OutContribWeights {
    float out_contrib_weights[];
};
layout(push_constant) uniform ContribPush {
    uint max_contrib;
    uint tile_row_offset;
} cpc;

#define TILE_ROW_OFFSET cpc.tile_row_offset

shared uint s_ids[BATCH];

// The band-local output row of pixel index idx (y * width + x).
#define CONTRIB_BASE(idx) ((idx - cpc.tile_row_offset * TILE * width) * cpc.max_contrib)

#define CONTRIB_STATE uint contrib_count[PIXELS];
#define CONTRIB_INIT(k) contrib_count[k] = 0u;
#define CONTRIB_STAGE(l, g) \
    s_ids[l] = g; \
    for (uint c = 0; c < CHANNELS; ++c) s_features[l * CHANNELS + c] = 0.0;
// Splat j contributes weight w to pixel slot k (before T is updated).
#define CONTRIB_ACCUMULATE(j, k, w) \
    { \
        const uint p_local = lid + k * wg; \
        const uvec2 px_local = tile_xy * TILE + uvec2(p_local % TILE, p_local / TILE); \
        const uint o = CONTRIB_BASE(px_local.y * width + px_local.x) + contrib_count[k]; \
        out_contrib_ids[o] = s_ids[j]; \
        out_contrib_weights[o] = w; \
        contrib_count[k] += 1u; \
        if (contrib_count[k] == cpc.max_contrib) done[k] = true; \
    }
// The host fills both outputs with the sentinels first (0xFFFFFFFF, 0.0): a per-pixel loop
// over the empty slots would spend lavapipe's loop budget (65,535 passes per invocation) on
// dense tiles. No other output.
#define BLEND_WRITE_ALL(k, idx)

#endif
