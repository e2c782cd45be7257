//! `IdentityConsistency`: Gaussian Grouping's 3D identity consistency term (`loss_cls_3d`) on
//! the GPU: sampled queries' k nearest sampled Gaussians by centre, then
//! `λ / (K·Q·k) · Σ KL(p_query ‖ p_neighbour)` with `p = softmax(classifier(identity))`, its
//! gradient **added** into the identity codes' gradient and the classifier's `[dW | db]`
//! (after the render's backward and the 2D identity loss wrote them, before Adam).
//!
//! Passes, two submissions with a small readback between:
//! 1. identity_knn: brute force, one invocation per query over every candidate, a private
//!    top-k list (1,000 × 200,000 distance evaluations: no build step, exact; see the shader).
//!    The neighbours (`Q × k` u32) come back to the host, which lists the distinct Gaussians
//!    touched (ascending) and, per Gaussian, its pairs in order (CSR): the gradient of a
//!    Gaussian that neighbours several queries is then gathered by one invocation in a fixed
//!    order (deterministic, no float atomics).
//! 2. identity_consistency_probs (softmax per distinct Gaussian) → identity_consistency_grad
//!    (KL, dL/dlogits, `dL/de` added per Gaussian) → identity_consistency_params (`[dW | db]`
//!    added, one invocation per parameter over the rows in order) → feature_loss_reduce.
//!
//! Sampling ([`sample_consistency`]) is on the host, seeded: the candidates are all Gaussians
//! when there are at most `max_points`, else a seeded partial Fisher–Yates draw of them; the
//! queries a draw from the candidates. Semantics: [`crate::reference::identity_consistency`].

use std::sync::Arc;

use super::identity_loss::{ReduceBindings, ReducePush};
use super::{check_len, finite_loss, groups_1d, GpuClassifier};
use crate::error::{Error, Result};
use crate::rng::SplitMix64;
use crate::shaders::{self, spec};
use crate::vk::{Buffer, Context, Pass, Recorder};

const WANTED_WG: u32 = 64;
const REDUCE_WG: u32 = 64;
/// Candidates per kNN dispatch (llvmpipe ends any shader loop after 65,535 iterations).
const KNN_CHUNK: u32 = 32_768;
/// The most neighbours per query the kNN pass keeps (`MAX_K` in identity_knn.comp).
pub const MAX_CONSISTENCY_K: u32 = 16;
/// Gaussian Grouping's defaults: 5 neighbours, 1,000 queries among at most 200,000 Gaussians.
pub const CONSISTENCY_K: u32 = 5;
pub const CONSISTENCY_QUERIES: u32 = 1000;
pub const CONSISTENCY_MAX_POINTS: u32 = 200_000;
/// A neighbour slot the kNN left empty.
pub const NO_NEIGHBOUR: u32 = u32::MAX;

/// One step's sampled Gaussians: candidates and queries (ids, each query a candidate).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConsistencySample {
    pub candidates: Vec<u32>,
    pub queries: Vec<u32>,
}

/// The first `take` of a seeded Fisher–Yates shuffle of `items` (splitmix64).
fn partial_shuffle(mut items: Vec<u32>, take: usize, rng: &mut SplitMix64) -> Vec<u32> {
    let take = take.min(items.len());
    for i in 0..take {
        let j = i + (rng.next_u64() % (items.len() - i) as u64) as usize;
        items.swap(i, j);
    }
    items.truncate(take);
    items
}

/// The candidates (all `n` Gaussians in order when `n ≤ max_points`, else `max_points` drawn)
/// and `min(queries, candidates)` queries drawn from them, from `seed`.
pub fn sample_consistency(n: u32, max_points: u32, queries: u32, seed: u64) -> ConsistencySample {
    let mut rng = SplitMix64(seed);
    let all: Vec<u32> = (0..n).collect();
    let candidates = if n <= max_points { all } else { partial_shuffle(all, max_points as usize, &mut rng) };
    let queries = partial_shuffle(candidates.clone(), queries as usize, &mut rng);
    ConsistencySample { candidates, queries }
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct KnnPush {
    num_queries: u32,
    num_candidates: u32,
    k: u32,
    begin: u32,
    end: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct RowsPush {
    num_rows: u32,
    classes: u32,
    dim: u32,
}

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct GradPush {
    num_rows: u32,
    classes: u32,
    dim: u32,
    scale: f32,
}

crate::bindings! {
    /// glsl/train/identity_knn.comp.
    struct KnnBindings {
        means: "Means",
        candidates: "Candidates",
        queries: "Queries",
        neighbours: "Neighbours",
        dist2: "Dist2",
        pos: "Pos",
    }
}

crate::bindings! {
    /// glsl/train/identity_consistency_probs.comp.
    struct ProbsBindings {
        rows: "Rows",
        identity: "Identity",
        params: "Params",
        probs: "Probs",
    }
}

crate::bindings! {
    /// glsl/train/identity_consistency_grad.comp.
    struct GradBindings {
        probs: "Probs",
        row_start: "RowStart",
        entries: "Entries",
        pair_rows: "PairRows",
        rows: "Rows",
        params: "Params",
        dz: "Dz",
        grad_identity: "GradIdentity",
        partials: "Partials",
    }
}

crate::bindings! {
    /// glsl/train/identity_consistency_params.comp.
    struct ParamsBindings {
        dz: "Dz",
        rows: "Rows",
        identity: "Identity",
        grads: "Grads",
    }
}

/// What one application of the term measured.
#[derive(Clone, Debug, Default)]
pub struct ConsistencyOutput {
    /// `λ · raw`.
    pub loss: f32,
    /// Mean KL over the pairs, over `K`.
    pub raw: f32,
    /// The kNN's neighbours `[Q × k]` (Gaussian ids, nearest first) and squared distances.
    pub neighbours: Vec<u32>,
    pub dist2: Vec<f32>,
    /// Distinct Gaussians touched.
    pub rows: u32,
}

/// The scene-side buffers the term reads and adds into.
#[derive(Clone, Copy)]
pub struct ConsistencyBuffers<'a> {
    /// `[N × 3]`.
    pub means: &'a Buffer,
    /// `[N × D]`.
    pub identity: &'a Buffer,
    /// `[N × D]`, added into.
    pub grad_identity: &'a Buffer,
    /// Gaussians in the scene.
    pub len: u32,
}

/// The distinct Gaussians of the pairs and each one's pairs (the host side of pass 2).
struct PairTable {
    rows: Vec<u32>,
    row_start: Vec<u32>,
    entries: Vec<u32>,
    pair_rows: Vec<u32>,
}

fn pair_table(queries: &[u32], neighbours: &[u32], k: usize) -> PairTable {
    let mut rows: Vec<u32> = queries.iter().chain(neighbours).copied().collect();
    rows.sort_unstable();
    rows.dedup();
    let row = |g: u32| rows.binary_search(&g).unwrap_or(0) as u32;
    let mut pair_rows = Vec::with_capacity(2 * neighbours.len());
    let mut counts = vec![0u32; rows.len() + 1];
    for (p, &nb) in neighbours.iter().enumerate() {
        let (rq, rn) = (row(queries[p / k]), row(nb));
        pair_rows.extend([rq, rn]);
        counts[rq as usize + 1] += 1;
        counts[rn as usize + 1] += 1;
    }
    for i in 1..counts.len() {
        counts[i] += counts[i - 1];
    }
    let row_start = counts.clone();
    let mut entries = vec![0u32; 2 * neighbours.len()];
    for p in 0..neighbours.len() {
        for role in 0..2 {
            let r = pair_rows[2 * p + role] as usize;
            entries[counts[r] as usize] = (p as u32) << 1 | role as u32;
            counts[r] += 1;
        }
    }
    PairTable { rows, row_start, entries, pair_rows }
}

pub struct IdentityConsistency {
    knn: Pass<KnnBindings<'static>>,
    probs: Pass<ProbsBindings<'static>>,
    grad: Pass<GradBindings<'static>>,
    params: Pass<ParamsBindings<'static>>,
    reduce: Pass<ReduceBindings<'static>>,
    wg: u32,
}

impl IdentityConsistency {
    pub fn new(ctx: &Arc<Context>) -> Result<Self> {
        let wg = ctx.info().workgroup_size(WANTED_WG);
        let spec = [(spec::WORKGROUP, wg)];
        Ok(Self {
            knn: Pass::new(ctx, shaders::IDENTITY_KNN, &spec)?,
            probs: Pass::new(ctx, shaders::IDENTITY_CONSISTENCY_PROBS, &spec)?,
            grad: Pass::new(ctx, shaders::IDENTITY_CONSISTENCY_GRAD, &spec)?,
            params: Pass::new(ctx, shaders::IDENTITY_CONSISTENCY_PARAMS, &spec)?,
            reduce: Pass::new(
                ctx,
                shaders::FEATURE_LOSS_REDUCE,
                &[(spec::WORKGROUP, ctx.info().workgroup_size(REDUCE_WG))],
            )?,
            wg,
        })
    }

    fn groups(&self, ctx: &Arc<Context>, n: u32) -> Result<[u32; 3]> {
        groups_1d(ctx.info(), u64::from(n.div_ceil(self.wg)))
    }

    /// The `k` nearest candidates of each query by the centres in `means` `[N × 3]` (`N = len`):
    /// neighbours `[Q × k]` (Gaussian ids, nearest first, [`NO_NEIGHBOUR`] past the finite
    /// candidates) and their squared distances. Outputs are poisoned before the pass.
    pub fn knn(
        &self,
        ctx: &Arc<Context>,
        means: &Buffer,
        len: u32,
        sample: &ConsistencySample,
        k: u32,
    ) -> Result<(Vec<u32>, Vec<f32>)> {
        if !(1..=MAX_CONSISTENCY_K).contains(&k) {
            return Err(Error::InvalidArgument(format!(
                "3D identity consistency: k = {k}, must be 1..={MAX_CONSISTENCY_K}"
            )));
        }
        if let Some(g) = sample.candidates.iter().chain(&sample.queries).find(|&&g| g >= len) {
            return Err(Error::InvalidArgument(format!("3D identity consistency: Gaussian {g} of a scene of {len}")));
        }
        if means.size() < u64::from(len) * 12 {
            return Err(Error::InvalidArgument(format!("3D identity consistency: means buffer too small for {len}")));
        }
        let nq = check_len("3D identity consistency queries", sample.queries.len())?;
        let nc = check_len("3D identity consistency candidates", sample.candidates.len())?;
        if nq == 0 {
            return Ok((Vec::new(), Vec::new()));
        }
        let slots = check_len("3D identity consistency neighbours", sample.queries.len() * k as usize)? as usize;
        // A zero-length buffer is not allowed: an empty candidate list gets one dummy element.
        let candidates =
            Buffer::from_slice(ctx, "consistency candidates", if nc == 0 { &[0u32][..] } else { &sample.candidates })?;
        let queries = Buffer::from_slice(ctx, "consistency queries", &sample.queries)?;
        let neighbours = Buffer::with_len::<u32>(ctx, "consistency neighbours", slots)?;
        let dist2 = Buffer::with_len::<f32>(ctx, "consistency dist2", slots)?;
        let pos = Buffer::with_len::<u32>(ctx, "consistency positions", slots)?;
        let mut rec = Recorder::new(ctx)?;
        rec.fill(&neighbours, 0xFFFF_FFFE, None)?;
        rec.fill(&dist2, 0x7FC0_0000, None)?;
        rec.fill(&pos, 0xFFFF_FFFE, None)?;
        let b = KnnBindings {
            means,
            candidates: &candidates,
            queries: &queries,
            neighbours: &neighbours,
            dist2: &dist2,
            pos: &pos,
        };
        let mut begin = 0;
        loop {
            let end = nc.min(begin + KNN_CHUNK);
            let push = KnnPush { num_queries: nq, num_candidates: nc, k, begin, end };
            rec.dispatch(&self.knn, &b, bytemuck::bytes_of(&push), self.groups(ctx, nq)?)?;
            if end == nc {
                break;
            }
            begin = end;
        }
        rec.submit_and_wait()?;
        Ok((neighbours.download(slots)?, dist2.download(slots)?))
    }

    /// The term on `sample` with `min(k, candidates)` neighbours per query and weight
    /// `lambda`: its gradient added into `scene.grad_identity` and `classifier.grads`. `Err`
    /// when a query has fewer neighbours than that (a NaN or Inf centre) or the loss is not
    /// finite (a NaN or Inf code or classifier).
    pub fn apply(
        &self,
        ctx: &Arc<Context>,
        scene: ConsistencyBuffers<'_>,
        classifier: &GpuClassifier,
        sample: &ConsistencySample,
        k: u32,
        lambda: f32,
    ) -> Result<ConsistencyOutput> {
        if !(lambda.is_finite() && lambda >= 0.0) {
            return Err(Error::InvalidArgument(format!("3D identity consistency weight λ = {lambda}")));
        }
        let k = k.min(check_len("3D identity consistency candidates", sample.candidates.len())?);
        if k == 0 || sample.queries.is_empty() {
            return Ok(ConsistencyOutput::default());
        }
        let (dim, classes) = (classifier.in_channels, classifier.out_channels);
        let codes = u64::from(scene.len) * u64::from(dim) * 4;
        if scene.identity.size() < codes || scene.grad_identity.size() < codes {
            return Err(Error::InvalidArgument(format!(
                "3D identity consistency: identity buffers too small for {} Gaussians of {dim} values",
                scene.len
            )));
        }
        let (neighbours, dist2) = self.knn(ctx, scene.means, scene.len, sample, k)?;
        if neighbours.iter().any(|&g| g >= scene.len) {
            return Err(Error::InvalidArgument(
                "3D identity consistency: a query found fewer neighbours than k: a Gaussian centre is NaN or Inf"
                    .into(),
            ));
        }
        let t = pair_table(&sample.queries, &neighbours, k as usize);
        let nrows = check_len("3D identity consistency rows", t.rows.len())?;
        let kk = classes as usize * t.rows.len();
        let rows = Buffer::from_slice(ctx, "consistency rows", &t.rows)?;
        let row_start = Buffer::from_slice(ctx, "consistency row starts", &t.row_start)?;
        let entries = Buffer::from_slice(ctx, "consistency entries", &t.entries)?;
        let pair_rows = Buffer::from_slice(ctx, "consistency pair rows", &t.pair_rows)?;
        let probs = Buffer::with_len::<f32>(ctx, "consistency probs", kk)?;
        let dz = Buffer::with_len::<f32>(ctx, "consistency dL/dlogits", kk)?;
        let partials = Buffer::with_len::<f32>(ctx, "consistency partials", t.rows.len())?;
        let out = Buffer::with_len::<f32>(ctx, "consistency loss", 2)?;
        let pairs = f64::from(k) * sample.queries.len() as f64;
        let inv_count = 1.0 / (f64::from(classes) * pairs);
        let mut rec = Recorder::new(ctx)?;
        for b in [&probs, &dz, &partials, &out] {
            rec.fill(b, 0x7FC0_0000, None)?; // NaN: an unwritten element shows
        }
        let push = RowsPush { num_rows: nrows, classes, dim };
        let b = ProbsBindings { rows: &rows, identity: scene.identity, params: &classifier.params, probs: &probs };
        rec.dispatch(&self.probs, &b, bytemuck::bytes_of(&push), self.groups(ctx, nrows)?)?;
        let gpush = GradPush { num_rows: nrows, classes, dim, scale: (f64::from(lambda) * inv_count) as f32 };
        let b = GradBindings {
            probs: &probs,
            row_start: &row_start,
            entries: &entries,
            pair_rows: &pair_rows,
            rows: &rows,
            params: &classifier.params,
            dz: &dz,
            grad_identity: scene.grad_identity,
            partials: &partials,
        };
        rec.dispatch(&self.grad, &b, bytemuck::bytes_of(&gpush), self.groups(ctx, nrows)?)?;
        let b = ParamsBindings { dz: &dz, rows: &rows, identity: scene.identity, grads: &classifier.grads };
        rec.dispatch(&self.params, &b, bytemuck::bytes_of(&push), self.groups(ctx, classifier.param_count())?)?;
        rec.no_barrier_next(); // the reduction reads the partials, written before the parameter pass
        let reduce = ReducePush { num_partials: nrows, lambda, inv_count: inv_count as f32 };
        let b = ReduceBindings { partials: &partials, loss_out: &out };
        rec.dispatch(&self.reduce, &b, bytemuck::bytes_of(&reduce), [1, 1, 1])?;
        rec.submit_and_wait()?;
        let v = out.download::<f32>(2)?;
        let (loss, raw) = finite_loss(&v).map_err(|_| {
            Error::InvalidArgument(format!(
                "3D identity consistency loss is {} (an identity code or the classifier holds NaN or Inf)",
                v[1]
            ))
        })?;
        Ok(ConsistencyOutput { loss, raw, neighbours, dist2, rows: nrows })
    }
}
