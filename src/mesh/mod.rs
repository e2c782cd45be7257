//! Mesh export by TSDF fusion (`vksplat mesh`): render a depth frame for every view, fuse them
//! into a truncated signed distance volume on the GPU, extract the zero level set with marching
//! cubes on the CPU, write a PLY mesh with vertex colours.
//!
//! Semantics are Open3D's `ScalableTSDFVolume` (what 2DGS's mesh extraction uses): the signed
//! distance of a voxel is the *projective* distance along the camera z axis,
//! `sdf = depth(pixel) − z_cam(voxel)`, positive in front of the surface; pixels with depth ≤ 0,
//! non-finite depth, depth > `depth_trunc` or alpha < `min_alpha` are skipped, as are voxels
//! behind the camera or more than `sdf_trunc` behind the surface; the stored value is
//! `min(sdf / sdf_trunc, 1)`, averaged over observations with weight 1 each, colour likewise.
//! One difference: the depth is read at the nearest pixel of the voxel centre's projection with
//! pixel centres at +0.5 (this project's camera convention), not at Open3D's integer centres.
//!
//! - [`DepthFrame`], [`DepthSource`]: what is fused, from any renderer. The 3DGS renderer's is
//!   [`GaussianMedianDepth`]; a surfel (2DGS) renderer implements `DepthSource` and is passed to
//!   [`extract_mesh`] instead.
//! - [`TsdfVolume`]: the GPU volume (glsl/mesh/tsdf_integrate.comp), chunked by z slices to fit the
//!   storage-buffer range, bounded in total by [`MeshOptions::max_voxels`].
//! - [`marching_cubes`]: CPU, table-driven, vertices shared between cells through an edge map.
//! - [`TriangleMesh`]: indexed triangles with vertex colours, topology checks, small-component
//!   removal; written by [`crate::io::save_mesh_ply`].
//! - [`params`]: the defaults (2DGS's `render.py`) and the volume bounds.

mod frame;
mod fuse;
mod grid;
mod marching_cubes;
pub mod params;
mod triangle_mesh;
mod tsdf;

pub use frame::{DepthFrame, DepthSource, FrameList, GaussianMedianDepth};
pub use fuse::{extract_mesh, fuse_frames, mesh_from_tsdf, MeshOptions, MeshReport, DEFAULT_MAX_VOXELS};
pub use grid::{TsdfGrid, TsdfParams, VoxelGrid};
pub use marching_cubes::{case_table, marching_cubes, CaseTriangles, SampledField};
pub use triangle_mesh::{EdgeReport, TriangleMesh};
pub use tsdf::{TsdfVolume, BYTES_PER_VOXEL};
