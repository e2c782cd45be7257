//! Plain f64 CPU implementations that the GPU passes are tested against.
//!
//! Written for clarity, never for speed: one Gaussian and one pixel at a time, in f64, with
//! every threshold named. The semantics are those of the reference implementations in the
//! field (Inria's `diff-gaussian-rasterization` for 3DGS); each module states where it
//! deliberately differs (e.g. culling of non-finite Gaussians) so the GPU can mirror it.
//!
//! - [`sh`]: real spherical harmonics to degree 3, colour from SH.
//! - [`planes`]: triplane / hexplane feature planes (bilinear sampling, its backward, the
//!   K-Planes regularisers).
//! - [`projection`]: what both kinds' projections share: the camera in f64, the non-finite
//!   checks, the near cull, the tile footprint, the SH colour, the per-scene loop.
//! - [`raster`]: what both splat kinds share between projection and outputs: blend thresholds,
//!   depth order, tile lists, the per-pixel weight walk and the pixel loop, behind [`Splat`].
//! - [`render3dgs`]: 3DGS forward projection, tile binning and alpha blending.
//! - [`render2dgs`]: 2DGS (surfel) forward: ray-splat transform, ray-splat intersection,
//!   normals, median depth and depth distortion.
//! - [`adapter`]: the residual Gaussian adapter's MLP (forward, backward) and residual scales.
//! - [`contributors`]: per pixel the first K contributing splats and their weights.
//! - [`features`]: N-channel feature rendering (Feature 3DGS) for both splat kinds, with the
//!   colour blend's weights.
//! - [`depth_loss`]: depth-prior losses (Pearson, patch Pearson, aligned inverse-depth L1).
//! - [`feature_loss`]: feature-map loss (bilinear resize, L1 / cosine) and the 1×1 decoder.
//! - [`hf_loss`]: the high-frequency (Haar detail band) L1 loss and its gradient.
//! - [`identity_loss`]: Gaussian Grouping's identity classifier and cross-entropy loss.
//! - [`loss`]: L1 + SSIM photometric loss and its gradient.
//! - [`mcmc`]: MCMC densification's relocation formula, position noise and regularisers.
//! - [`surface`]: 2DGS surface regularizers (normal from depth, normal consistency, depth
//!   distortion) and their gradients.
//! - [`skinning`]: linear blend skinning of a Gaussian's mean and rotation, and its backward.
//! - [`tsdf`]: TSDF fusion of depth frames (Open3D semantics).
//! - [`gpu`]: the GPU renderer's projections as these records (what the GPU-vs-reference tests
//!   blend).

pub mod adapter;
pub mod contributors;
pub mod depth_loss;
pub mod feature_loss;
pub mod features;
pub mod gpu;
pub mod hf_loss;
pub mod identity_consistency;
pub mod identity_loss;
pub mod loss;
pub mod mcmc;
pub mod planes;
pub mod projection;
pub mod raster;
pub mod render2dgs;
pub mod render3dgs;
pub mod sh;
pub mod skinning;
pub mod surface;
pub mod tsdf;

pub use features::{
    rasterize_features, rasterize_surfel_features, render_features, render_surfel_features, scene_features,
    FeatureImage,
};
pub use gpu::{gaussians_from_gpu, surfels_from_gpu};
pub use raster::Splat;
pub use render2dgs::{
    project_surfels, rasterize_surfels, render_surfels, surfels_from_3dgs, ProjectedSurfel, SurfelImage,
};
pub use render3dgs::{
    depth_order, project, project_with, rasterize, render, render_with, tile_grid, tile_lists, tile_rect, CullReason,
    ProjectedGaussian, ReferenceImage, ReferenceOptions,
};
pub use sh::{color_from_sh, eval_sh, sh_basis};
pub use tsdf::{integrate_tsdf, ReferenceTsdf};
