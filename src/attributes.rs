//! Per-Gaussian attributes as data: one [`AttributeSpec`] per attribute says how many floats a
//! Gaussian holds, how they are activated, which Adam group (and default learning rate) trains
//! them, their PLY property names, what densification does with them and whether checkpoints
//! carry them. A [`Schema`] is the ordered list of a scene's attributes: the five core ones of
//! 3DGS first (`means`, `log_scales`, `quats`, `opacity_logits`, `sh`, in that order, which the
//! projection passes rely on), then any extra ones (feature vectors, identity codes, skinning
//! weights, ...).
//!
//! Scene upload ([`crate::render::GpuScene`]), gradients, Adam ([`crate::train::TrainStep`]),
//! densification ([`crate::train::Densifier`]), PLY read/write ([`crate::io::ply`]) and
//! checkpoints ([`crate::train::Checkpoint`]) iterate over the schema, so adding an attribute
//! is one spec plus the passes that use it.

use serde::{Deserialize, Serialize};

use crate::error::{Error, Result};

/// Name of the core attribute holding the world-space centres (3 floats).
pub const MEANS: &str = "means";
/// Per-axis log standard deviations (3 floats; surfels use the first two).
pub const LOG_SCALES: &str = "log_scales";
/// Rotation quaternion (w, x, y, z), not necessarily normalised (4 floats).
pub const QUATS: &str = "quats";
/// Opacity logit (1 float).
pub const OPACITY_LOGITS: &str = "opacity_logits";
/// Spherical-harmonic colour coefficients, `[coefficient][rgb]` (3 (degree + 1)² floats).
pub const SH: &str = "sh";
/// The extra attribute of rendered feature vectors (`feat_0 … feat_{C-1}` in PLY files).
pub const FEATURES: &str = "features";
/// The extra attribute of per-Gaussian identity codes (Gaussian Grouping; `obj_dc_0 …
/// obj_dc_{D-1}` in PLY files).
pub const IDENTITY: &str = "identity";
/// Mip-Splatting's 3D smoothing filter: per Gaussian the standard deviation of an isotropic
/// Gaussian convolved with it (`filter_3D` in PLY files, Mip-Splatting's own name).
pub const FILTER_3D: &str = "filter_3d";

/// The core attributes' names in schema order.
pub const CORE: [&str; 5] = [MEANS, LOG_SCALES, QUATS, OPACITY_LOGITS, SH];

/// How the stored (raw) floats become the value a pass uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Activation {
    /// Used as stored.
    Identity,
    /// `exp(x)` (log-scales).
    Exp,
    /// `1 / (1 + exp(-x))` (opacity logits).
    Sigmoid,
    /// Divided by its norm (quaternions).
    Normalize,
    /// Spherical harmonics evaluated in the view direction, `max(SH · basis + 0.5, 0)`.
    SphericalHarmonics,
}

/// Which Adam group trains an attribute.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Optimizer {
    /// Not trained: Adam leaves it (and its moments) alone.
    Frozen,
    /// One group: every float of the attribute steps with the group's rate.
    Adam { group: String, lr: f32 },
    /// Two groups per row: the first `head` floats of each Gaussian's row step with `head_group`'s
    /// rate, the rest with `group`'s (SH: the DC term and the higher bands).
    AdamHead { head: u32, head_group: String, head_lr: f32, group: String, lr: f32 },
}

/// The PLY properties an attribute is stored as.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum PlyNames {
    /// The core attributes' fixed Inria layout (handled by [`crate::io::ply`] itself).
    Inria,
    /// `<prefix>_0 … <prefix>_{width − 1}` (float), written after the Inria properties.
    Indexed(String),
    /// One float property of this name (an attribute of width 1), after the Inria properties.
    Single(String),
    /// Not stored in PLY files.
    None,
}

/// What densification does with an attribute's rows.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum DensifyRule {
    /// Clones and both split children copy the parent's floats.
    Copy,
    /// Split children are sampled inside the parent Gaussian (the centres; glsl
    /// `densify_split`); clones copy.
    SplitSample,
    /// Split children's log-scales shrink by ln(1.6) (glsl `densify_split`); clones copy.
    SplitShrink,
    /// Clones and split children start at this value (the parent keeps its own).
    Fill(f32),
}

/// One per-Gaussian attribute. Pruning always drops a pruned Gaussian's rows; new Gaussians'
/// Adam moments always start at zero.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AttributeSpec {
    pub name: String,
    /// Floats per Gaussian.
    pub width: u32,
    pub activation: Activation,
    pub optimizer: Optimizer,
    pub ply: PlyNames,
    pub densify: DensifyRule,
    /// Checkpoints store it (its values and both Adam moments). One that is not stored starts
    /// at `init` on resume.
    pub checkpoint: bool,
    /// The value a Gaussian's floats start at when nothing else gives one (new scenes, a
    /// checkpoint that does not store the attribute).
    pub init: f32,
}

impl AttributeSpec {
    /// An extra attribute of `width` floats trained by Adam group `name` at `lr`, stored in PLY
    /// files as `<ply_prefix>_0 …`, copied by densification, checkpointed, starting at 0.
    pub fn trained(name: &str, width: u32, lr: f32, ply_prefix: &str) -> Self {
        Self {
            name: name.to_string(),
            width,
            activation: Activation::Identity,
            optimizer: Optimizer::Adam { group: name.to_string(), lr },
            ply: PlyNames::Indexed(ply_prefix.to_string()),
            densify: DensifyRule::Copy,
            checkpoint: true,
            init: 0.0,
        }
    }

    /// Feature 3DGS's rendered feature vectors: `channels` floats, learning rate 1e-3, PLY
    /// `feat_0 … feat_{C−1}`, copied by densification, starting at 0.
    pub fn features(channels: u32) -> Self {
        Self::trained(FEATURES, channels, 1e-3, "feat")
    }

    /// Gaussian Grouping's identity codes: `dim` floats, learning rate 2.5e-3 (the reference's
    /// `feature_lr`), PLY `obj_dc_0 … obj_dc_{D−1}`, copied by densification (clones and split
    /// children keep the parent's code, as colour). A new run draws the starting values itself
    /// ([`crate::train::identity::initial_identity`]); `init` (0) is only the fallback.
    pub fn identity(dim: u32) -> Self {
        Self::trained(IDENTITY, dim, 2.5e-3, "obj_dc")
    }

    /// Mip-Splatting's 3D filter (one float, the filter's standard deviation in world units;
    /// [`crate::train::filter_3d`]): not trained (recomputed from the training cameras), PLY
    /// property `filter_3D`, copied by densification (and recomputed right after), checkpointed.
    pub fn filter_3d() -> Self {
        Self {
            name: FILTER_3D.to_string(),
            width: 1,
            activation: Activation::Identity,
            optimizer: Optimizer::Frozen,
            ply: PlyNames::Single("filter_3D".to_string()),
            densify: DensifyRule::Copy,
            checkpoint: true,
            init: 0.0,
        }
    }

    /// The PLY property names of this attribute (empty for the Inria layout and `None`).
    pub fn ply_names(&self) -> Vec<String> {
        match &self.ply {
            PlyNames::Indexed(prefix) => (0..self.width).map(|i| format!("{prefix}_{i}")).collect(),
            PlyNames::Single(name) => vec![name.clone()],
            PlyNames::Inria | PlyNames::None => Vec::new(),
        }
    }

    fn core(name: &str, width: u32, activation: Activation, optimizer: Optimizer, densify: DensifyRule) -> Self {
        Self {
            name: name.to_string(),
            width,
            activation,
            optimizer,
            ply: PlyNames::Inria,
            densify,
            checkpoint: true,
            init: 0.0,
        }
    }
}

fn adam(group: &str, lr: f32) -> Optimizer {
    Optimizer::Adam { group: group.to_string(), lr }
}

/// A scene's attributes, in buffer order: the five core attributes first, then the extra ones.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Schema {
    attributes: Vec<AttributeSpec>,
}

/// The 3DGS paper's Adam groups and default learning rates (the trainer sets the position rate
/// per step, scaled by the scene extent).
pub mod groups {
    pub const POSITION: &str = "position";
    pub const SCALE: &str = "scale";
    pub const ROTATION: &str = "rotation";
    pub const OPACITY: &str = "opacity";
    pub const SH_DC: &str = "sh_dc";
    pub const SH_REST: &str = "sh_rest";
}

impl Schema {
    /// The five core attributes of a scene with SH `degree` (0..=3).
    pub fn core(sh_degree: u32) -> Self {
        use groups::*;
        let k = (sh_degree + 1) * (sh_degree + 1);
        let attributes = vec![
            AttributeSpec::core(MEANS, 3, Activation::Identity, adam(POSITION, 1.6e-4), DensifyRule::SplitSample),
            AttributeSpec::core(LOG_SCALES, 3, Activation::Exp, adam(SCALE, 5e-3), DensifyRule::SplitShrink),
            AttributeSpec::core(QUATS, 4, Activation::Normalize, adam(ROTATION, 1e-3), DensifyRule::Copy),
            AttributeSpec::core(OPACITY_LOGITS, 1, Activation::Sigmoid, adam(OPACITY, 2.5e-2), DensifyRule::Copy),
            AttributeSpec::core(
                SH,
                3 * k,
                Activation::SphericalHarmonics,
                Optimizer::AdamHead {
                    head: 3,
                    head_group: SH_DC.to_string(),
                    head_lr: 2.5e-3,
                    group: SH_REST.to_string(),
                    lr: 2.5e-3 / 20.0,
                },
                DensifyRule::Copy,
            ),
        ];
        Self { attributes }
    }

    /// The schema with `spec` appended. Refuses a name, an Adam group or a PLY property that is
    /// already used, a width of 0, and a core-layout (`PlyNames::Inria`) extra.
    pub fn with(mut self, spec: AttributeSpec) -> Result<Self> {
        let bad = |why: String| Err(Error::InvalidArgument(format!("attribute {:?}: {why}", spec.name)));
        if spec.width == 0 {
            return bad("width 0".into());
        }
        if !spec.init.is_finite() {
            return bad(format!("initial value {}", spec.init));
        }
        if self.attributes.iter().any(|a| a.name == spec.name) {
            return bad("the scene already has an attribute of that name".into());
        }
        if matches!(spec.densify, DensifyRule::SplitSample | DensifyRule::SplitShrink) {
            return bad("only the core centres and log-scales follow the split pass's rules".into());
        }
        if let DensifyRule::Fill(v) = spec.densify {
            if !v.is_finite() {
                return bad(format!("densification fill value {v}"));
            }
        }
        if spec.ply == PlyNames::Inria {
            return bad("only the core attributes use the Inria PLY layout".into());
        }
        if matches!(spec.ply, PlyNames::Single(_)) && spec.width != 1 {
            return bad(format!("a single PLY property holds one float, not {}", spec.width));
        }
        let taken: Vec<String> = self.attributes.iter().flat_map(|a| a.ply_names()).collect();
        if let Some(clash) = spec.ply_names().into_iter().find(|n| taken.contains(n) || is_inria_property(n)) {
            return bad(format!("PLY property {clash:?} is already used"));
        }
        let new_groups = optimizer_groups(&spec.optimizer);
        if let Some(g) =
            self.attributes.iter().flat_map(|a| optimizer_groups(&a.optimizer)).find(|g| new_groups.contains(g))
        {
            return bad(format!("Adam group {g:?} already trains another attribute"));
        }
        self.attributes.push(spec);
        Ok(self)
    }

    /// Every attribute, core first, in buffer order.
    pub fn attributes(&self) -> &[AttributeSpec] {
        &self.attributes
    }

    /// The extra (non-core) attributes.
    pub fn extra(&self) -> &[AttributeSpec] {
        &self.attributes[CORE.len()..]
    }

    pub fn len(&self) -> usize {
        self.attributes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.attributes.is_empty()
    }

    /// Position of attribute `name` in buffer order.
    pub fn index(&self, name: &str) -> Option<usize> {
        self.attributes.iter().position(|a| a.name == name)
    }

    pub fn get(&self, name: &str) -> Option<&AttributeSpec> {
        self.attributes.iter().find(|a| a.name == name)
    }

    /// SH degree of the core `sh` attribute.
    pub fn sh_degree(&self) -> u32 {
        let k = self.attributes[4].width / 3;
        (0..=3).find(|d| (d + 1) * (d + 1) == k).unwrap_or(0)
    }

    /// Floats per Gaussian over every attribute.
    pub fn floats_per_gaussian(&self) -> u64 {
        self.attributes.iter().map(|a| u64::from(a.width)).sum()
    }

    /// The core schema of `sh_degree` followed by `extra`, unchecked (callers validate).
    pub(crate) fn from_parts(sh_degree: u32, extra: impl IntoIterator<Item = AttributeSpec>) -> Self {
        let mut s = Self::core(sh_degree);
        s.attributes.extend(extra);
        s
    }

    /// Checks the invariants a schema read from a file must hold: the core attributes first,
    /// with their widths for some SH degree (their rules are always the engine's own,
    /// [`Schema::core`]), and each extra one acceptable to [`Schema::with`].
    pub fn validated(attributes: Vec<AttributeSpec>) -> Result<Self> {
        if attributes.len() < CORE.len() {
            return Err(Error::InvalidArgument(format!(
                "schema of {} attributes lacks the core five",
                attributes.len()
            )));
        }
        let k3 = attributes[4].width;
        let degree = (0..=3u32).find(|d| 3 * (d + 1) * (d + 1) == k3).ok_or_else(|| {
            Error::InvalidArgument(format!("attribute sh has {k3} floats, which fits no SH degree 0..=3"))
        })?;
        let core = Self::core(degree);
        for (want, got) in core.attributes.iter().zip(&attributes) {
            if want.name != got.name || want.width != got.width {
                return Err(Error::InvalidArgument(format!(
                    "schema: core attribute {:?} ({} floats) expected, found {:?} ({} floats)",
                    want.name, want.width, got.name, got.width
                )));
            }
        }
        // The core attributes are the engine's own: their rules are not read from files.
        let mut schema = core;
        for spec in attributes.into_iter().skip(CORE.len()) {
            schema = schema.with(spec)?;
        }
        Ok(schema)
    }
}

/// The Adam groups an optimizer setting names.
fn optimizer_groups(o: &Optimizer) -> Vec<String> {
    match o {
        Optimizer::Frozen => Vec::new(),
        Optimizer::Adam { group, .. } => vec![group.clone()],
        Optimizer::AdamHead { head_group, group, .. } => vec![head_group.clone(), group.clone()],
    }
}

/// Whether `name` is one of the Inria layout's properties (never an extra attribute's).
fn is_inria_property(name: &str) -> bool {
    const FIXED: [&str; 14] = [
        "x", "y", "z", "nx", "ny", "nz", "opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3",
    ];
    FIXED.contains(&name) || name.starts_with("f_dc_") || name.starts_with("f_rest_")
}

/// Learning rates by Adam group for one step. A group not set here uses the rate its attribute
/// declares.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct LearningRates {
    rates: Vec<(String, f32)>,
}

impl LearningRates {
    pub fn new() -> Self {
        Self::default()
    }

    /// Sets `group`'s rate (replacing an earlier one).
    pub fn set(&mut self, group: &str, lr: f32) -> &mut Self {
        match self.rates.iter_mut().find(|(g, _)| g == group) {
            Some(e) => e.1 = lr,
            None => self.rates.push((group.to_string(), lr)),
        }
        self
    }

    /// `group`'s rate, or `default`.
    pub fn get(&self, group: &str, default: f32) -> f32 {
        self.rates.iter().find(|(g, _)| g == group).map_or(default, |(_, lr)| *lr)
    }

    /// The groups set, in the order they were first set.
    pub fn groups(&self) -> impl Iterator<Item = (&str, f32)> {
        self.rates.iter().map(|(g, lr)| (g.as_str(), *lr))
    }
}

/// One extra attribute's values on the host: `width` floats per Gaussian, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct AttributeData {
    pub spec: AttributeSpec,
    pub values: Vec<f32>,
}

/// The attribute a PLY property family `<prefix>_<i>` is read as, for the families the engine
/// knows (`feat`: [`AttributeSpec::features`]; `obj_dc`: [`AttributeSpec::identity`], Gaussian
/// Grouping's PLY). Others are skipped as unknown properties.
pub fn known_ply_family(prefix: &str, width: u32) -> Option<AttributeSpec> {
    match prefix {
        "feat" => Some(AttributeSpec::features(width)),
        "obj_dc" => Some(AttributeSpec::identity(width)),
        _ => None,
    }
}

/// The single-property attribute stored as PLY property `name`, if the engine knows one
/// (`filter_3D`: Mip-Splatting's 3D filter).
pub fn known_ply_single(name: &str) -> Option<AttributeSpec> {
    match name {
        "filter_3D" => Some(AttributeSpec::filter_3d()),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn core_schema_and_extras() {
        let s = Schema::core(3);
        assert_eq!(s.attributes().iter().map(|a| a.name.as_str()).collect::<Vec<_>>(), CORE);
        assert_eq!(s.floats_per_gaussian(), 3 + 3 + 4 + 1 + 48);
        assert_eq!(s.sh_degree(), 3);
        let s = s.with(AttributeSpec::features(16)).expect("features");
        assert_eq!(s.extra().len(), 1);
        assert_eq!(s.get(FEATURES).map(|a| a.width), Some(16));
        assert!(s.clone().with(AttributeSpec::features(4)).is_err(), "duplicate name");
        let mut clash = AttributeSpec::trained("other", 2, 1e-3, "feat");
        assert!(s.clone().with(clash.clone()).is_err(), "PLY names clash");
        clash.ply = PlyNames::Indexed("f_rest".into());
        assert!(Schema::core(0).with(clash.clone()).is_err(), "Inria names clash");
        clash.ply = PlyNames::Indexed("tag".into());
        clash.optimizer = adam(groups::POSITION, 1.0);
        assert!(Schema::core(0).with(clash).is_err(), "group clash");
        let s = s.with(AttributeSpec::identity(16)).expect("identity beside features");
        assert_eq!(s.get(IDENTITY).map(|a| a.ply_names()[15].clone()), Some("obj_dc_15".to_string()));
        assert_eq!(known_ply_family("obj_dc", 8), Some(AttributeSpec::identity(8)));
        let json = serde_json::to_string(&s).expect("serialise");
        let back: Schema = serde_json::from_str(&json).expect("deserialise");
        assert_eq!(Schema::validated(back.attributes().to_vec()).expect("valid"), s);
    }

    #[test]
    fn learning_rates_fall_back_to_defaults() {
        let mut lr = LearningRates::new();
        lr.set("a", 1.0).set("a", 2.0);
        assert_eq!(lr.get("a", 0.5), 2.0);
        assert_eq!(lr.get("b", 0.5), 0.5);
    }
}
