//! The 3D identity consistency term of identity training (Gaussian Grouping's
//! `loss_cls_3d`, [`crate::kernels::IdentityConsistency`]) as a training step applies it:
//! every `every` iterations (`--identity-3d-every`, 5; 0 = off), after the render's backward
//! and before Adam, 1,000 queries among at most 200,000 Gaussians, drawn from the run's seed
//! and the iteration (deterministic), k = 5, weight `lambda` (`--lambda-identity-3d`, 2).

use std::sync::Arc;

use crate::attributes::IDENTITY;
use crate::error::{Error, Result};
use crate::kernels::{
    sample_consistency, ConsistencyBuffers, ConsistencyOutput, GpuClassifier, IdentityConsistency, CONSISTENCY_K,
    CONSISTENCY_MAX_POINTS, CONSISTENCY_QUERIES,
};
use crate::render::{GpuGradients, GpuScene};
use crate::rng::SplitMix64;
use crate::vk::Context;

/// Gaussian Grouping's weight of the 3D term.
pub const DEFAULT_LAMBDA_3D: f32 = 2.0;
/// Every this many iterations by default.
pub const DEFAULT_EVERY_3D: u32 = 5;

/// The term's passes and schedule.
pub struct Consistency3d {
    term: IdentityConsistency,
    pub every: u32,
    pub lambda: f32,
    seed: u64,
}

impl Consistency3d {
    pub fn new(ctx: &Arc<Context>, every: u32, lambda: f32, seed: u64) -> Result<Self> {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("--lambda-identity-3d {lambda}: must be a finite number ≥ 0")));
        }
        Ok(Self { term: IdentityConsistency::new(ctx)?, every, lambda, seed })
    }

    /// At the iterations it is due (`iteration % every == 0`): the term on `scene`, its
    /// gradient added into `grads`' identity gradient and `classifier.grads`.
    pub fn apply(
        &self,
        ctx: &Arc<Context>,
        scene: &GpuScene,
        grads: &GpuGradients,
        classifier: &GpuClassifier,
        iteration: u32,
    ) -> Result<Option<ConsistencyOutput>> {
        if self.every == 0 || !iteration.is_multiple_of(self.every) || scene.is_empty() {
            return Ok(None);
        }
        let missing = || Error::InvalidArgument("3D identity consistency: the scene has no identity attribute".into());
        let buffers = ConsistencyBuffers {
            means: scene.means(),
            identity: scene.attribute(IDENTITY).ok_or_else(missing)?,
            grad_identity: grads.attribute(IDENTITY).ok_or_else(missing)?,
            len: scene.len(),
        };
        let seed = SplitMix64(self.seed ^ 0x3D1D_C0DE ^ u64::from(iteration).rotate_left(32)).next_u64();
        let sample = sample_consistency(scene.len(), CONSISTENCY_MAX_POINTS, CONSISTENCY_QUERIES, seed);
        let out = self
            .term
            .apply(ctx, buffers, classifier, &sample, CONSISTENCY_K, self.lambda)
            .map_err(|e| Error::InvalidArgument(format!("iteration {iteration}: {e}")))?;
        Ok(Some(out))
    }
}
