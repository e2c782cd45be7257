// feature_loss_common.glsl: what the feature-loss passes (feature_resize_loss,
// feature_resize_backward) share: their push constants and the tap tables of the
// align_corners=True bilinear resize (semantics: src/reference/feature_loss.rs).
//
// Images are channel-major [channels x height x width] f32 (element c*H*W + y*W + x).
//
// The tap tables are one u32 buffer named `taps` (declared by the including pass), built
// once per size pair on the host (kernels::FeatureLoss) in f32 exactly as PyTorch computes
// them (scale = (in - 1) / (out - 1) in f32, s = scale * i, i0 = int(s), i1 = i0 + (i0 < in - 1),
// w1 = s - i0, w0 = 1 - w1), so the forward and the backward read the very same weights:
//   [0, 4 out_h)                     y taps: i0[out_h], i1[out_h], w0 bits[out_h], w1 bits[out_h]
//   [4 out_h, 4 out_h + 4 out_w)     x taps, the same four arrays
//   then 2 in_h words                per input row y: [lo, hi) of the output rows with a
//                                    nonzero weight on it (lo = hi = 0 if none)
//   then 2 in_w words                the same per input column
// The backward is a gather over those ranges (no atomics), so it is deterministic.
#ifndef VKSPLAT_FEATURE_LOSS_COMMON_GLSL
#define VKSPLAT_FEATURE_LOSS_COMMON_GLSL

struct FeatureLossParams {
    uint channels;  // K: channels of the image the loss sees (decoded, if a decoder ran)
    uint in_h;      // its size
    uint in_w;
    uint out_h;     // the target's size
    uint out_w;
    uint kind;      // 0: L1, 1: cosine
    float lambda;   // the loss is lambda * raw
    float inv_count; // 1 / (K out_h out_w) for L1, 1 / (out_h out_w) for cosine
    float eps;      // cosine: 1e-8
};

#define FEATURE_LOSS_L1 0u
#define FEATURE_LOSS_COSINE 1u

uint tap_y_i0(uint i) { return taps[i]; }
uint tap_y_i1(uint i, uint out_h) { return taps[out_h + i]; }
float tap_y_w0(uint i, uint out_h) { return uintBitsToFloat(taps[2u * out_h + i]); }
float tap_y_w1(uint i, uint out_h) { return uintBitsToFloat(taps[3u * out_h + i]); }

uint tap_x_base(uint out_h) { return 4u * out_h; }

// Weight of input index `v` in output index `i` along an axis whose four arrays start at
// `base` and hold `n` entries each.
float tap_weight(uint base, uint n, uint i, uint v) {
    float w = 0.0;
    if (taps[base + i] == v) w += uintBitsToFloat(taps[base + 2u * n + i]);
    if (taps[base + n + i] == v) w += uintBitsToFloat(taps[base + 3u * n + i]);
    return w;
}

#endif
