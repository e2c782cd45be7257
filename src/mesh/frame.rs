//! What the TSDF fuses: a [`DepthFrame`] (a camera and its per-pixel surface depth, colour and
//! alpha), from any renderer through the [`DepthSource`] trait. [`GaussianMedianDepth`] is the
//! 3DGS one (median depth); a surfel (2DGS) renderer plugs in by implementing `DepthSource`.

use crate::camera::Camera;
use crate::error::{Error, Result};
use crate::render::{GpuScene, RenderOptions, RenderOutputs, Renderer};

/// One view to fuse, row-major (`index = y · width + x`) at the camera's size.
#[derive(Clone, Debug, PartialEq)]
pub struct DepthFrame {
    pub camera: Camera,
    /// Surface depth along the camera's z axis (not along the ray); ≤ 0 or non-finite = none.
    pub depth: Vec<f32>,
    /// Surface colour (background removed), interleaved RGB in [0, 1].
    pub rgb: Vec<f32>,
    /// Coverage `1 − T_final`; pixels below `TsdfParams::min_alpha` are not fused.
    pub alpha: Vec<f32>,
}

impl DepthFrame {
    pub fn pixels(&self) -> usize {
        self.camera.width as usize * self.camera.height as usize
    }

    /// Checks the array lengths against the camera and that the camera is usable.
    pub fn validate(&self) -> Result<()> {
        let n = self.pixels();
        if n == 0 {
            return Err(Error::InvalidArgument(format!(
                "depth frame of {}x{} pixels is empty",
                self.camera.width, self.camera.height
            )));
        }
        if self.depth.len() != n || self.alpha.len() != n || self.rgb.len() != 3 * n {
            return Err(Error::InvalidArgument(format!(
                "depth frame {}x{}: {} depths, {} alphas, {} colour values (want {n}, {n}, {})",
                self.camera.width,
                self.camera.height,
                self.depth.len(),
                self.alpha.len(),
                self.rgb.len(),
                3 * n
            )));
        }
        let c = &self.camera;
        let finite = [c.fx, c.fy, c.cx, c.cy].iter().all(|v| v.is_finite())
            && c.world_to_camera.to_cols_array().iter().all(|v| v.is_finite());
        if !finite || c.fx <= 0.0 || c.fy <= 0.0 {
            return Err(Error::InvalidArgument(format!(
                "depth frame camera has non-finite or non-positive intrinsics/pose (fx {}, fy {})",
                c.fx, c.fy
            )));
        }
        if c.model != crate::camera::CameraModel::Pinhole {
            return Err(Error::InvalidArgument(format!(
                "meshing integrates depth through pinhole cameras; this view's camera is {}",
                c.model.name()
            )));
        }
        Ok(())
    }

    /// A frame from a 3DGS render: the median depth (where the transmittance first drops below
    /// 0.5), alpha = 1 − T, and the colour with the background removed and un-premultiplied,
    /// `(rgb − T·background) / alpha` clamped to [0, 1] (0 where alpha is 0).
    pub fn from_render(camera: &Camera, out: &RenderOutputs, background: [f32; 3]) -> Self {
        let rgb = out
            .rgb
            .chunks_exact(3)
            .zip(&out.alpha)
            .flat_map(|(c, &a)| {
                let t = 1.0 - a;
                std::array::from_fn::<f32, 3, _>(|k| {
                    if a > 0.0 {
                        ((c[k] - t * background[k]) / a).clamp(0.0, 1.0)
                    } else {
                        0.0
                    }
                })
            })
            .collect();
        Self { camera: *camera, depth: out.median_depth.clone(), rgb, alpha: out.alpha.clone() }
    }
}

/// A renderer that produces depth frames. The meshing pipeline only talks to this trait.
pub trait DepthSource {
    /// Renders `camera`'s view.
    fn render_depth(&mut self, camera: &Camera) -> Result<DepthFrame>;
}

/// 3DGS median depth from the GPU renderer ([`DepthFrame::from_render`]).
pub struct GaussianMedianDepth<'a> {
    pub renderer: &'a mut Renderer,
    pub scene: &'a GpuScene,
    pub options: RenderOptions,
}

impl DepthSource for GaussianMedianDepth<'_> {
    fn render_depth(&mut self, camera: &Camera) -> Result<DepthFrame> {
        let out = self.renderer.render(self.scene, camera, &self.options)?;
        Ok(DepthFrame::from_render(camera, &out, self.options.background))
    }
}

/// Frames already in memory (tests, tools): `render_depth` returns the frame whose camera
/// equals the one asked for.
pub struct FrameList(pub Vec<DepthFrame>);

impl DepthSource for FrameList {
    fn render_depth(&mut self, camera: &Camera) -> Result<DepthFrame> {
        self.0
            .iter()
            .find(|f| f.camera == *camera)
            .cloned()
            .ok_or_else(|| Error::InvalidArgument("no stored depth frame for this camera".into()))
    }
}
