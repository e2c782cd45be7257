// lib/records.glsl: the per-splat screen-space gradient records the backward passes exchange
// (blend backward -> backward_reduce -> sh_backward -> project_backward / project_2dgs_backward)
// and Rust reads (`Renderer::download_screen_gradients`). The one definition of their layouts:
// build.rs turns every `const uint` line below into `vksplat::shaders::records::NAME`.
// Offsets are in floats from the start of a splat's record; vectors are consecutive floats.
#ifndef VKSPLAT_RECORDS_GLSL
#define VKSPLAT_RECORDS_GLSL

// 3DGS record (grad2d / isect_partials rows).
const uint GAUSS_LEN = 12u;     // floats per 3DGS record
const uint GAUSS_MEAN2D = 0u;   // dL/dmean2d x, y (pixels)
const uint GAUSS_CONIC = 2u;    // dL/d conic a, b, c (of power = -0.5 (a dx^2 + c dy^2) - b dx dy)
const uint GAUSS_OPACITY = 5u;  // dL/d opacity (after the sigmoid)
const uint GAUSS_RGB = 6u;      // dL/d colour r, g, b
const uint GAUSS_DEPTH = 9u;    // dL/d camera depth
const uint GAUSS_ABSGRAD = 10u; // sum over pixels of |dL/dmean2d| x, y

// 2DGS surfel record.
const uint SURFEL_LEN = 20u;     // floats per surfel record
const uint SURFEL_MEAN2D = 0u;   // dL/dmean2d x, y (pixels; the low-pass fallback only)
const uint SURFEL_NORMAL = 2u;   // dL/d camera-frame normal x, y, z (the facing-flipped one)
const uint SURFEL_OPACITY = 5u;  // dL/d opacity
const uint SURFEL_RGB = 6u;      // dL/d colour r, g, b
const uint SURFEL_TU = 9u;       // dL/d ray-splat transform row Tu (3)
const uint SURFEL_TV = 12u;      // dL/d row Tv (3)
const uint SURFEL_TW = 15u;      // dL/d row Tw (3)
const uint SURFEL_ABSGRAD = 18u; // sum over pixels of |dL/dTu.z|, |dL/dTv.z|

// Feature-pass records (backward/blend_features_backward*, one chunk of CH feature channels per
// pass): the screen-space part of the kind's record, then dL/d feature c0 + c for c < CH.
// backward/feature_records.comp adds the screen part into the kind's record (whose offsets
// these mirror) and writes the feature gradients out.
const uint FGAUSS_MEAN2D = 0u;     // as GAUSS_MEAN2D
const uint FGAUSS_CONIC = 2u;      // as GAUSS_CONIC
const uint FGAUSS_OPACITY = 5u;    // as GAUSS_OPACITY
const uint FGAUSS_FEATURES = 6u;   // the chunk's feature gradients; length 6 + CH
const uint FSURFEL_MEAN2D = 0u;    // as SURFEL_MEAN2D
const uint FSURFEL_OPACITY = 2u;   // as SURFEL_OPACITY
const uint FSURFEL_TU = 3u;        // as SURFEL_TU, SURFEL_TV, SURFEL_TW (3 each)
const uint FSURFEL_TV = 6u;
const uint FSURFEL_TW = 9u;
const uint FSURFEL_FEATURES = 12u; // length 12 + CH

#endif
