// loss_common.glsl: the SSIM window and constants shared by the loss passes.
#ifndef VKSPLAT_LOSS_COMMON_GLSL
#define VKSPLAT_LOSS_COMMON_GLSL

// Normalised 11-tap Gaussian, sigma 1.5 (the 2D window is its outer product), as 3DGS uses.
const float SSIM_WINDOW[11] = float[11](0.001028380, 0.007598758, 0.036000772, 0.109360690, 0.213005538,
    0.266011725, 0.213005538, 0.109360690, 0.036000772, 0.007598758, 0.001028380);
// Rows per invocation of the fused passes (loss_ssim, loss_ssim_back).
const int SSIM_BAND_ROWS = 8;

// Tap k of the window, 0 outside 0..10.
float ssim_tap(int k) {
    return k >= 0 && k <= 10 ? SSIM_WINDOW[clamp(k, 0, 10)] : 0.0;
}

// The weights input row i (0 .. SSIM_BAND_ROWS + 9, image row y0 + i - 5) of a band at y0
// carries into output rows first .. first + 3: tap i - o of output row o, 0 outside the window.
// The fused passes unroll their row loop, so i is a constant and all of this folds: a
// window read with a variable index costs lavapipe a copy of the whole array per read (a
// version indexing a padded table in a rolled loop ran 2x slower than the separable passes).
vec4 ssim_band_weights(int i, int first) {
    return vec4(ssim_tap(i - first), ssim_tap(i - first - 1), ssim_tap(i - first - 2), ssim_tap(i - first - 3));
}

const float SSIM_C1 = 0.0001; // 0.01^2
const float SSIM_C2 = 0.0009; // 0.03^2

// Images are interleaved RGB, row-major: element (x, y, c) at (y * width + x) * 3 + c.
struct LossParams {
    uint width;
    uint height;
    float lambda;   // total = (1 - lambda) L1 + lambda (1 - SSIM)
    float inv_count; // 1 / (3 * kept pixels): width * height * 3 without a mask
    uint has_mask;   // 0: every pixel kept, the mask buffer is not read
};

// Masks: mask[pixel] is 1.0 (keep) or 0.0 (exclude). The loss is that of the masked images
// m x and m y, with means over the kept elements (see src/reference/loss.rs); multiplying by
// 1.0 is exact, so without a mask the values are bit-identical to the unmasked passes.

#endif
