// depth_loss_common.glsl: what the depth-prior loss passes (depth_loss_stats, depth_loss_reduce,
// depth_loss_backward) share: their push constants, the rendered quantity compared with the
// prior, and the segment statistics. src/reference/depth_loss.rs defines the losses.
#ifndef VKSPLAT_DEPTH_LOSS_COMMON_GLSL
#define VKSPLAT_DEPTH_LOSS_COMMON_GLSL

// Losses.
const uint DEPTH_LOSS_PEARSON = 0u;
const uint DEPTH_LOSS_PATCH_PEARSON = 1u;
const uint DEPTH_LOSS_ALIGNED = 2u;
// Floats per segment in the stats buffer: count, mean R, mean P, Σ(R−r̄)², Σ(P−p̄)², Σ(R−r̄)(P−p̄),
// Σ|R − (s·P + o)| (aligned), then (patches, written by depth_loss_stats) 1/q, corr/srr' and
// whether the patch's correlation is defined.
const uint SEGMENT_FLOATS = 10u;
// Floats in the coefficient buffer depth_loss_reduce writes: global defined, r̄, p̄, 1/q,
// corr/srr', global weight, per-patch weight, 1 / pixels (aligned).
const uint COEF_FLOATS = 8u;
// The render-variance floor of Pearson's r, per pixel (reference::depth_loss::PEARSON_EPS).
const float PEARSON_EPS = 1e-12;

struct DepthLossParams {
    uint width;
    uint height;
    uint disparity;   // 1: R = A / D (0 where D ≤ 0); 0: R = D
    uint loss;        // DEPTH_LOSS_*
    uint chunks;      // segments over the whole image (CHUNK_PIXELS each, the last partial)
    uint chunk_pixels;
    uint side;        // the patch grid (patch-pearson): side, offsets, patches per row / column
    uint ox;
    uint oy;
    uint nx;
    uint ny;
    float global_weight; // of the global Pearson term (pearson: 1)
    float local_weight;  // of the patches' mean (patch-pearson)
    float lambda;        // the depth term's weight this step
    float scale;         // aligned: prior → inverse depth
    float offset;
    uint accumulate;     // 1: depth_loss_backward adds to grad_depth (another term's gradient)
};

// The rendered quantity at pixel i (reference::depth_loss::rendered).
float rendered_value(float d, float a, uint disparity) {
    if (disparity == 0u) return d;
    return d > 0.0 ? a / d : 0.0;
}

// Whether a prior of spread² `spp` over `n` pixels around mean `mp` is constant (no
// information: loss 0, gradient 0). The f64 reference tests spp ≤ 0; f32 centring leaves a
// constant prior a spread of a few ulps, so anything below a millionth of the mean counts.
bool prior_constant(float spp, float n, float mp) {
    const float floor_ = 1e-6 * abs(mp);
    return !(spp > n * floor_ * floor_);
}

#endif
