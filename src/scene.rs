//! `GaussianScene`: a 3DGS scene on the host, in the engine's raw (pre-activation) SoA layout,
//! the same layout the GPU buffers, gradients and Adam moments use (see docs/architecture.md); and
//! the vocabulary the renderers share: [`SplatKind`], [`CullReason`].

use crate::attributes::{AttributeData, AttributeSpec, Schema};
use crate::camera::{Camera, CameraModel};
use crate::error::{Error, Result};

/// What the splats of a scene are. Both kinds share [`GaussianScene`]'s SoA layout.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash)]
pub enum SplatKind {
    /// 3D Gaussians (3DGS): three scales.
    #[default]
    Gaussian3d,
    /// 2D Gaussian surfels (2DGS): two tangent scales `log_scales[0..2]`; `log_scales[2]` is
    /// ignored; the rotation's third column is the normal (see `reference::render2dgs`).
    Surfel2d,
}

impl SplatKind {
    /// "3dgs" or "2dgs".
    pub fn name(self) -> &'static str {
        match self {
            SplatKind::Gaussian3d => "3dgs",
            SplatKind::Surfel2d => "2dgs",
        }
    }
}

/// Why a projection (the GPU's or the reference's, either kind) culled a splat.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CullReason {
    /// An input or intermediate was NaN, Inf or beyond f32 range (see `reference::render3dgs`).
    NonFinite,
    /// `p_view.z <= camera.near`.
    NearPlane,
    /// The 2D covariance determinant is not positive (a surfel: seen exactly edge-on, or a
    /// degenerate screen box).
    DegenerateCovariance,
    /// The tile rectangle is empty: the radius box misses the image.
    OutsideImage,
}

/// Number of SH coefficients per colour channel for `degree` (0..=3): (degree + 1)².
pub fn sh_coeffs(degree: u32) -> usize {
    ((degree + 1) * (degree + 1)) as usize
}

/// Per-Gaussian parameters, before activation:
/// - `means`: world-space centres.
/// - `log_scales`: per-axis log standard deviations (scale = exp).
/// - `quats`: rotation as (w, x, y, z), not necessarily normalised.
/// - `opacity_logits`: opacity = sigmoid(logit).
/// - `sh`: `len() * sh_coeffs(sh_degree) * 3` floats, laid out `[gaussian][coefficient][rgb]`;
///   coefficient 0 is the DC term (colour = SH · basis + 0.5, clamped at 0).
/// - `extra`: the scene's extra attributes ([`crate::attributes`]: feature vectors, identity
///   codes, ...), each `len() · width` floats, in schema order after the five above.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct GaussianScene {
    pub means: Vec<[f32; 3]>,
    pub log_scales: Vec<[f32; 3]>,
    pub quats: Vec<[f32; 4]>,
    pub opacity_logits: Vec<f32>,
    pub sh_degree: u32,
    pub sh: Vec<f32>,
    pub extra: Vec<AttributeData>,
}

impl GaussianScene {
    /// A scene from flat SoA arrays (means and log-scales 3 per Gaussian, quats 4, opacity 1,
    /// SH `coeffs × 3`), as buffers and files store them. Lengths are checked by `validate`.
    pub fn from_flat(
        means: &[f32],
        log_scales: &[f32],
        quats: &[f32],
        opacity_logits: Vec<f32>,
        sh: Vec<f32>,
        sh_degree: u32,
    ) -> Self {
        Self {
            means: means.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            log_scales: log_scales.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
            quats: quats.chunks_exact(4).map(|c| [c[0], c[1], c[2], c[3]]).collect(),
            opacity_logits,
            sh_degree,
            sh,
            extra: Vec::new(),
        }
    }

    /// A scene from one flat array per attribute of `schema`, in schema order (what
    /// [`attribute_values`](Self::attribute_values) gives back). Lengths are checked.
    pub fn from_attribute_values(schema: &Schema, mut values: Vec<Vec<f32>>) -> Result<Self> {
        if values.len() != schema.len() {
            return Err(Error::InvalidArgument(format!(
                "scene: {} attribute arrays for a schema of {}",
                values.len(),
                schema.len()
            )));
        }
        let extra: Vec<Vec<f32>> = values.split_off(crate::attributes::CORE.len());
        let [means, log_scales, quats, opacity, sh]: [Vec<f32>; 5] =
            values.try_into().map_err(|_| Error::InvalidArgument("scene: core attributes".into()))?;
        let n = means.len() / 3;
        for (v, spec) in [&means, &log_scales, &quats, &opacity, &sh].into_iter().zip(schema.attributes()) {
            if v.len() != n * spec.width as usize {
                return Err(Error::InvalidArgument(format!(
                    "scene: attribute {:?} has {} values, {} expected for {n} Gaussians",
                    spec.name,
                    v.len(),
                    n * spec.width as usize
                )));
            }
        }
        let mut scene = Self::from_flat(&means, &log_scales, &quats, opacity, sh, schema.sh_degree());
        for (spec, values) in schema.extra().iter().zip(extra) {
            scene.add_attribute(spec.clone(), values)?;
        }
        Ok(scene)
    }

    /// Adds an extra attribute with its values (`len() · spec.width` floats).
    pub fn add_attribute(&mut self, spec: AttributeSpec, values: Vec<f32>) -> Result<()> {
        self.schema().with(spec.clone())?;
        let want = self.len() * spec.width as usize;
        if values.len() != want {
            return Err(Error::InvalidArgument(format!(
                "attribute {:?}: {} values, {want} expected for {} Gaussians",
                spec.name,
                values.len(),
                self.len()
            )));
        }
        self.extra.push(AttributeData { spec, values });
        Ok(())
    }

    /// The scene's attributes: the core five of its SH degree, then its extra ones.
    pub fn schema(&self) -> Schema {
        Schema::from_parts(self.sh_degree.min(3), self.extra.iter().map(|a| a.spec.clone()))
    }

    /// Every attribute's values as one flat array, in schema order.
    pub fn attribute_values(&self) -> Vec<&[f32]> {
        let mut v: Vec<&[f32]> = vec![
            bytemuck::cast_slice(&self.means),
            bytemuck::cast_slice(&self.log_scales),
            bytemuck::cast_slice(&self.quats),
            &self.opacity_logits,
            &self.sh,
        ];
        v.extend(self.extra.iter().map(|a| a.values.as_slice()));
        v
    }

    /// The values of attribute `name` (core or extra).
    pub fn attribute(&self, name: &str) -> Option<&[f32]> {
        let i = self.schema().index(name)?;
        Some(self.attribute_values()[i])
    }

    /// This scene with Mip-Splatting's 3D filter (its `filter_3d` attribute) folded into the core
    /// parameters and the attribute removed: log-scales `½·ln(s² + f²)`, opacity logits of
    /// `sigmoid(l)·Π s / sqrt(s² + f²)` (in f64), so any 3DGS renderer draws what the filter does
    /// (up to rounding; a factor that rounds to opacity 0 gets the logit of the smallest positive
    /// f32). `None` when the scene has no such attribute.
    pub fn baked_filter_3d(&self) -> Option<Self> {
        let filter = self.attribute(crate::attributes::FILTER_3D)?;
        let mut out = self.clone();
        out.extra.retain(|a| a.spec.name != crate::attributes::FILTER_3D);
        for (i, &f) in filter.iter().enumerate() {
            let f = f64::from(f);
            if f == 0.0 || !f.is_finite() {
                continue;
            }
            let mut factor = 1.0f64;
            for ls in &mut out.log_scales[i] {
                let s = f64::from(*ls).exp();
                let smoothed = (s * s + f * f).sqrt();
                factor *= s / smoothed;
                *ls = smoothed.ln() as f32;
            }
            let logit = f64::from(out.opacity_logits[i]);
            let o = (1.0 / (1.0 + (-logit).exp()) * factor).max(f64::from(f32::MIN_POSITIVE));
            out.opacity_logits[i] = (o / (1.0 - o)).ln() as f32;
        }
        Some(out)
    }

    /// The rows of the Gaussians `keep` (in that order): every attribute, core and extra.
    pub fn select(&self, keep: &[usize]) -> Self {
        let mut s = Self { sh_degree: self.sh_degree, ..Self::default() };
        let k3 = self.coeffs() * 3;
        for &i in keep {
            s.means.push(self.means[i]);
            s.log_scales.push(self.log_scales[i]);
            s.quats.push(self.quats[i]);
            s.opacity_logits.push(self.opacity_logits[i]);
            s.sh.extend_from_slice(&self.sh[i * k3..(i + 1) * k3]);
        }
        s.extra = self
            .extra
            .iter()
            .map(|a| {
                let w = a.spec.width as usize;
                let values = keep.iter().flat_map(|&i| a.values[i * w..(i + 1) * w].iter().copied()).collect();
                AttributeData { spec: a.spec.clone(), values }
            })
            .collect();
        s
    }

    pub fn len(&self) -> usize {
        self.means.len()
    }

    pub fn is_empty(&self) -> bool {
        self.means.is_empty()
    }

    /// SH coefficients per channel.
    pub fn coeffs(&self) -> usize {
        sh_coeffs(self.sh_degree)
    }

    /// The `[coefficient][rgb]` block of Gaussian `i`.
    pub fn sh_of(&self, i: usize) -> &[f32] {
        let k = self.coeffs() * 3;
        &self.sh[i * k..(i + 1) * k]
    }

    /// Checks that all arrays agree in length and the SH degree is 0..=3. Values are not
    /// checked here (non-finite Gaussians are culled by the renderer).
    pub fn validate(&self) -> Result<()> {
        let n = self.len();
        if self.sh_degree > 3 {
            return Err(Error::InvalidArgument(format!("SH degree {} (0..=3 supported)", self.sh_degree)));
        }
        let lens = [
            ("log_scales", self.log_scales.len(), n),
            ("quats", self.quats.len(), n),
            ("opacity_logits", self.opacity_logits.len(), n),
            ("sh", self.sh.len(), n * self.coeffs() * 3),
        ];
        for (name, got, want) in lens {
            if got != want {
                return Err(Error::InvalidArgument(format!(
                    "scene: {name} has {got} values, {want} expected for {n} Gaussians"
                )));
            }
        }
        for a in &self.extra {
            let want = n * a.spec.width as usize;
            if a.values.len() != want {
                return Err(Error::InvalidArgument(format!(
                    "scene: attribute {:?} has {} values, {want} expected for {n} Gaussians",
                    a.spec.name,
                    a.values.len()
                )));
            }
        }
        Schema::validated(self.schema().attributes().to_vec())?;
        Ok(())
    }

    /// A robust centre and size of the scene: the per-axis median of the finite means, and the
    /// 90th percentile of their distances from it (outliers and floaters do not move either).
    /// `None` if no mean is finite.
    pub fn robust_bounds(&self) -> Option<([f32; 3], f32)> {
        let finite: Vec<[f32; 3]> = self.means.iter().copied().filter(|m| m.iter().all(|v| v.is_finite())).collect();
        if finite.is_empty() {
            return None;
        }
        let median = |mut v: Vec<f32>| {
            v.sort_by(f32::total_cmp);
            v[v.len() / 2]
        };
        let centre = [0, 1, 2].map(|a| median(finite.iter().map(|m| m[a]).collect()));
        let mut dist: Vec<f32> = finite
            .iter()
            .map(|m| ((m[0] - centre[0]).powi(2) + (m[1] - centre[1]).powi(2) + (m[2] - centre[2]).powi(2)).sqrt())
            .collect();
        dist.sort_by(f32::total_cmp);
        let radius = dist[(dist.len() - 1) * 9 / 10];
        Some((centre, radius))
    }

    /// The default view of the scene: [`Camera::orbit`] around [`robust_bounds`](Self::robust_bounds)'
    /// centre with a 60° horizontal field of view, at 2.2× the robust radius (so the bulk of the
    /// scene fills the frame), `azimuth` and `elevation` in degrees. Its near plane is 3DGS's
    /// fixed 0.2, so a scene under ~0.1 across lies in front of it and renders black: the CLI
    /// uses [`framed_orbit_camera`](Self::framed_orbit_camera); this one stays as it was (the
    /// golden images are rendered with it).
    pub fn orbit_camera(&self, width: u32, height: u32, azimuth_deg: f32, elevation_deg: f32) -> Camera {
        let (centre, radius) = self.robust_bounds().unwrap_or(([0.0; 3], 1.0));
        let distance = 2.2 * radius.max(1e-3);
        Camera::orbit(
            width,
            height,
            60f32.to_radians(),
            glam::Vec3::from(centre),
            distance,
            azimuth_deg.to_radians(),
            elevation_deg.to_radians(),
        )
    }
    /// What the framed orbit views look at: the per-axis median of the finite centres, and the
    /// 90th-percentile distance from it (the origin and 1 without finite centres).
    pub fn framing(&self) -> ([f64; 3], f64) {
        let finite: Vec<[f32; 3]> = self.means.iter().copied().filter(|m| m.iter().all(|v| v.is_finite())).collect();
        Self::framing_of(&finite)
    }

    fn framing_of(finite: &[[f32; 3]]) -> ([f64; 3], f64) {
        if finite.is_empty() {
            return ([0.0f64; 3], 1.0f64);
        }
        let median = |mut v: Vec<f32>| {
            v.sort_by(f32::total_cmp);
            f64::from(v[v.len() / 2])
        };
        let c = [0, 1, 2].map(|a| median(finite.iter().map(|m| m[a]).collect()));
        let mut d: Vec<f64> =
            finite.iter().map(|m| (0..3).map(|a| (f64::from(m[a]) - c[a]).powi(2)).sum::<f64>().sqrt()).collect();
        d.sort_by(f64::total_cmp);
        (c, d[(d.len() - 1) * 9 / 10])
    }

    /// An orbit camera that frames the scene whatever its size: [`orbit_camera`](Self::orbit_camera)'s
    /// direction and framing (the robust centre, 2.2× the robust radius at a 60° horizontal
    /// field of view), or `distance` from the centre when given, with the near plane below the
    /// scene: 3DGS's 0.2, or half the depth of the nearest 1% of the Gaussians in front of the
    /// camera where that is closer (so the floaters nearest the camera do not decide it). The
    /// bounds are computed in f64. Errors, as a sentence, where no finite camera frames the
    /// means (positions near the f32 range, or a non-positive `distance`).
    pub fn framed_orbit_camera(
        &self,
        width: u32,
        height: u32,
        azimuth_deg: f32,
        elevation_deg: f32,
        distance: Option<f32>,
    ) -> std::result::Result<Camera, String> {
        self.framed_orbit_camera_with(width, height, azimuth_deg, elevation_deg, distance, 60.0, CameraModel::Pinhole)
    }

    /// [`framed_orbit_camera`](Self::framed_orbit_camera) with a horizontal field of view of
    /// `fov_deg` degrees and projection `model`: a pinhole's `fx = (w/2) / tan(fov/2)`; an
    /// orthographic camera shows what that pinhole shows at the scene centre's depth
    /// (`fx / distance` pixels per unit); a fisheye's field of view is equidistant
    /// (`fx = (w/2) / (fov/2)`, so 180° reaches the image edge at 90° off the axis).
    #[allow(clippy::too_many_arguments)]
    pub fn framed_orbit_camera_with(
        &self,
        width: u32,
        height: u32,
        azimuth_deg: f32,
        elevation_deg: f32,
        distance: Option<f32>,
        fov_deg: f32,
        model: CameraModel,
    ) -> std::result::Result<Camera, String> {
        let fov = fov_deg.to_radians();
        let fov_limit = if matches!(model, CameraModel::Fisheye { .. }) { 360.0 } else { 180.0 };
        if !(fov_deg > 0.0 && fov_deg < fov_limit) {
            return Err(format!(
                "field of view {fov_deg}°: must be in (0, {fov_limit}) degrees for a {} camera",
                model.name()
            ));
        }
        let finite: Vec<[f32; 3]> = self.means.iter().copied().filter(|m| m.iter().all(|v| v.is_finite())).collect();
        let (centre, radius) = Self::framing_of(&finite);
        let dist = match distance {
            Some(d) if !(d.is_finite() && d > 0.0) => return Err(format!("--distance {d}: must be a positive number")),
            Some(d) => f64::from(d),
            None => 2.2 * if radius > 0.0 { radius } else { 1e-3 },
        };
        let extent = centre.iter().map(|v| v.abs()).fold(radius, f64::max) + dist;
        if !(extent.is_finite() && extent < 1e18) {
            return Err(format!(
                "the Gaussians' positions (centre [{:.3e}, {:.3e}, {:.3e}], 90th-percentile radius {radius:.3e}) are too large \
                 to frame: an orbit camera there is out of the f32 range the renderer computes in",
                centre[0], centre[1], centre[2]
            ));
        }
        let mut camera = Camera::orbit(
            width,
            height,
            60f32.to_radians(),
            glam::Vec3::new(centre[0] as f32, centre[1] as f32, centre[2] as f32),
            dist as f32,
            azimuth_deg.to_radians(),
            elevation_deg.to_radians(),
        );
        let focal = match model {
            CameraModel::Pinhole => Camera::focal_from_fov(fov, width) as f64,
            CameraModel::Orthographic => Camera::focal_from_fov(fov, width) as f64 / dist,
            CameraModel::Fisheye { .. } => f64::from(width) / f64::from(fov),
        };
        camera.fx = focal as f32;
        camera.fy = focal as f32;
        camera.model = model;
        if !(camera.world_to_camera.is_finite() && camera.fx.is_finite() && camera.fx > 0.0) {
            return Err("no finite orbit camera frames these positions".into());
        }
        let w = camera.world_to_camera.as_dmat4();
        let mut depths: Vec<f64> = finite
            .iter()
            .map(|m| w.transform_point3(glam::DVec3::new(f64::from(m[0]), f64::from(m[1]), f64::from(m[2]))).z)
            .filter(|&z| z > 0.0)
            .collect();
        if !depths.is_empty() {
            depths.sort_by(f64::total_cmp);
            let nearest = depths[(depths.len() - 1) / 100];
            if nearest < f64::from(camera.near) {
                camera.near = (0.5 * nearest).max(f64::from(f32::MIN_POSITIVE)) as f32;
            }
        }
        Ok(camera)
    }
}
