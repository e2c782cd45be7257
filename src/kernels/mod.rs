//! One typed wrapper per GLSL pass (or small family of passes): buffers in, buffers out,
//! dispatch sizes worked out from the device. Each wrapper records into a caller's
//! [`Recorder`](crate::vk::Recorder), so passes compose into one submission, and offers a
//! synchronous convenience call for tests and tools.

mod adam;
mod adapter;
mod compact;
mod depth_loss;
mod feature_decoder;
mod feature_loss;
mod fill;
mod gather;
mod hf_loss;
mod identity_consistency;
mod identity_loss;
mod loop_probe;
mod loss;
mod mlp;
mod planes;
mod present_pack;
mod radix_sort;
mod scan;
mod skinning;
mod step_gate;
mod surface;
mod surfel_maps;
mod weighted_l1;

/// The kernel variants live with the profile that picks them (`vk::DeviceProfile`).
pub use crate::vk::{ScanVariant, SortVariant};
pub use adam::{Adam, AdamStep};
pub use adapter::{
    Adapter, AdapterScratch, GpuMlp, MlpParams, ResidualScales, ADAPTER_OUT, MLP_MAX_INPUT, MLP_MAX_LAYERS,
    MLP_MAX_WIDTH,
};
pub use compact::{Compact, CompactScratch};
pub use depth_loss::{DepthPriorInput, DepthPriorLoss, DepthPriorLossKind, DepthPriorLossSettings, DepthPriorScratch};
pub use feature_decoder::{DecoderScratch, FeatureDecoder, FeatureDecoderParams, GpuFeatureDecoder, DECODER_LR};
pub use feature_loss::{
    finite_loss, resize_taps_f32, FeatureLoss, FeatureLossConfig, FeatureLossKind, FeatureLossOutput,
    FeatureLossScratch, FeatureLossShape, FEATURE_COSINE_EPS,
};
pub use fill::Fill;
pub use gather::Gather;
pub use hf_loss::{HfScratch, HighFrequencyLoss, HF_MAX_LEVELS};
pub use identity_consistency::{
    sample_consistency, ConsistencyBuffers, ConsistencyOutput, ConsistencySample, IdentityConsistency, CONSISTENCY_K,
    CONSISTENCY_MAX_POINTS, CONSISTENCY_QUERIES, MAX_CONSISTENCY_K, NO_NEIGHBOUR,
};
pub use identity_loss::{
    check_classes, ClassifierParams, GpuClassifier, IdentityLoss, IdentityLossOutput, IdentityLossScratch,
    CLASSIFIER_LR, MAX_IDENTITY_CLASSES,
};
pub use loop_probe::{LoopProbe, LOOP_PROBE_ITERATIONS};
pub use loss::{mask_values, LossMask, LossScratch, PhotometricLoss};
pub use mlp::{Mlp, MlpScratch, MlpVariant};
pub use planes::{
    FeaturePlanes, GpuPlanes, PlaneCombine, PlaneInfo, PlaneLayout, PlaneRegularizer, PlaneScratch, HEXPLANE_AXES,
    MAX_PLANE_CHANNELS, MAX_PLANE_LEVELS, MAX_PLANE_RESOLUTION, TRIPLANE_AXES,
};
pub use present_pack::{quantise_u8, PresentPack, TexelOrder};
pub use radix_sort::{RadixSort, SortScratch, DIGIT_BITS};
pub use scan::{Scan, ScanKind, ScanScratch};
pub use skinning::{
    joint_rows_and_rotation, GpuJointPose, GpuSkinWeights, JointGradScratch, Skinning, JOINT_GRAD_WIDTH,
};
pub use step_gate::{StepGate, GATE_NOT_FINITE, GATE_OVERFLOW};
pub use surface::{
    SurfaceGrads, SurfaceHostMaps, SurfaceIntrinsics, SurfaceLoss, SurfaceLossOutput, SurfaceMaps, SurfaceScratch,
    SurfaceWeights,
};
pub use surfel_maps::{SplitMaps, SurfelFrameMaps, SurfelMaps};
pub use weighted_l1::WeightedL1;

use crate::error::{Error, Result};
use crate::vk::{Buffer, DeviceInfo};

/// Rows of floats inside a buffer: row r's first float at `r · stride + offset` (the feature
/// planes' and the MLP's inputs and outputs: a pass can read or write some columns of wider
/// rows).
#[derive(Clone, Copy)]
pub struct FeatureRows<'a> {
    pub buffer: &'a Buffer,
    pub stride: u32,
    pub offset: u32,
}

impl<'a> FeatureRows<'a> {
    /// Rows of exactly `width` floats, packed.
    pub fn packed(buffer: &'a Buffer, width: u32) -> Self {
        Self { buffer, stride: width, offset: 0 }
    }

    pub(crate) fn check(&self, what: &str, rows: u32, width: u32) -> Result<()> {
        if self.offset.checked_add(width).is_none_or(|end| end > self.stride) {
            return Err(Error::InvalidArgument(format!(
                "{what}: {width} floats at offset {} of rows of {}",
                self.offset, self.stride
            )));
        }
        if rows == 0 {
            return Ok(());
        }
        let need = u64::from(rows - 1) * u64::from(self.stride) + u64::from(self.offset) + u64::from(width);
        check_capacity(
            what,
            self.buffer,
            u32::try_from(need)
                .map_err(|_| Error::InvalidArgument(format!("{what}: {need} floats exceed u32 indexing")))?,
        )
    }
}

/// Workgroup grid for `groups` workgroups of 1D work: rows of at most the device's
/// x-limit; shaders read the flat id with `flat_workgroup_id()` (glsl/lib/common.glsl).
pub fn groups_1d(info: &DeviceInfo, groups: u64) -> Result<[u32; 3]> {
    let max_x = info.max_workgroup_count[0].max(1) as u64;
    if groups <= max_x {
        return Ok([groups as u32, 1, 1]);
    }
    let rows = groups.div_ceil(max_x);
    if rows > info.max_workgroup_count[1] as u64 {
        return Err(Error::InvalidArgument(format!("{groups} workgroups exceed the device's dispatch limits")));
    }
    // Every row full except possibly extra groups past `groups`: shaders bound-check by n.
    Ok([max_x as u32, rows as u32, 1])
}

/// Number of subgroups a workgroup of `wg` invocations can have at most on this device.
pub(crate) fn max_subgroups(info: &DeviceInfo, wg: u32) -> u32 {
    let smallest = if info.subgroup_size_pinned { info.subgroup_size } else { info.min_subgroup_size };
    wg.div_ceil(smallest.max(1))
}

/// Checks that a host-side element count fits the u32 indexing of the passes.
pub fn check_len(what: &str, n: usize) -> Result<u32> {
    u32::try_from(n).map_err(|_| Error::InvalidArgument(format!("{what}: {n} elements exceed u32 indexing")))
}

/// Checks that `buffer` holds at least `n` u32.
pub(crate) fn check_capacity(what: &str, buffer: &crate::vk::Buffer, n: u32) -> Result<()> {
    if (buffer.size() / 4) < n as u64 {
        return Err(Error::InvalidArgument(format!(
            "{what}: buffer {:?} holds {} u32, {n} needed",
            buffer.name(),
            buffer.size() / 4
        )));
    }
    Ok(())
}
