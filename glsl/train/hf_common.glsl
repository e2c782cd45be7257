// train/hf_common.glsl: what the high-frequency loss passes share (src/reference/hf_loss.rs
// defines the loss): the push constants of one pyramid level and the Haar bands of a 2x2 block.
#ifndef VKSPLAT_HF_COMMON_GLSL
#define VKSPLAT_HF_COMMON_GLSL

// Most pyramid levels (--hf-levels).
#define HF_MAX_LEVELS 8

struct HfLevel {
    // The level's input: width x height texels (level 0: the images; above: the pyramid).
    uint in_width;
    uint in_height;
    // Blocks of this level: floor(in / 2) per axis.
    uint out_width;
    uint out_height;
    // 1 at level 0 (input = rendered - target, masked), else 0 (input = pyramid at in_offset).
    uint first;
    uint has_mask;
    // Texel offsets into the pyramid / validity buffers of the input (above level 0) and of
    // this level's LL output.
    uint in_offset;
    uint out_offset;
    // First per-workgroup partial of this level.
    uint partial_offset;
    // 1 when a level above this one exists (its gradient flows into LL), backward only.
    uint has_upper;
    uint level;
};

// Detail bands (LH, HL, HH) of the block a b / c d, orthonormal Haar.
vec3 haar_details(float a, float b, float c, float d) {
    return vec3(a + b - c - d, a - b + c - d, a - b - c + d) * 0.5;
}

#endif
