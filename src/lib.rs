//! vksplat: Gaussian splatting on raw Vulkan compute.
//!
//! Layers (each talks only to the one below): `kernels` (one typed wrapper per GLSL pass)
//! over `vk` (the only place raw `ash` lives). See docs/architecture.md for the picture.

pub mod attributes;
pub mod avatar;
pub mod bench;
pub mod camera;
pub mod dataset;
pub mod error;
pub mod io;
pub mod kernels;
pub mod mesh;
pub mod reference;
pub mod render;
pub mod rig;
pub mod rng;
pub mod scene;
pub mod shaders;
pub mod train;
#[cfg(feature = "viewer")]
pub mod viewer;
pub mod vk;

pub use error::{Error, Result};

/// The README's Rust example, compiled by `cargo test` (its doc tests) so the guide cannot drift
/// from the API.
#[cfg(doctest)]
#[doc = include_str!("../README.md")]
struct ReadmeDoctests;
