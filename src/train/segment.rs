//! Per-pixel object ids of a scene trained with identity codes (`vksplat segment`): the
//! `identity` attribute rendered like features (background 0), the classifier's logits per
//! pixel (the 1×1 decoder pass on the GPU, glsl/train/feature_decode.comp), the argmax over
//! the classes on the host (ties: the lowest id), and 0 where the accumulated alpha is below
//! 0.5 (nothing there to label). Also a picture of the ids, a distinct hue per id, and the
//! segmentation metrics of `vksplat eval --objects` (mean IoU and pixel accuracy against
//! per-view object masks, [`SegmentationMetrics`], [`evaluate_segmentation`]).

use std::collections::BTreeMap;
use std::sync::Arc;

use crate::attributes::IDENTITY;
use crate::camera::Camera;
use crate::dataset::DatasetView;
use crate::error::{Error, Result};
use crate::kernels::{ClassifierParams, FeatureDecoder, GpuClassifier};
use crate::render::{FeatureInput, GpuScene, RenderOptions, Renderer};
use crate::scene::GaussianScene;
use crate::vk::{Buffer, Context, Recorder};

/// Pixels whose accumulated alpha is below this are background (id 0).
pub const SEGMENT_ALPHA: f32 = 0.5;

/// A view's object ids, row-major from the top-left.
#[derive(Clone, Debug, PartialEq)]
pub struct Segmentation {
    pub width: u32,
    pub height: u32,
    pub ids: Vec<u32>,
}

/// The id of one pixel: the argmax of its `logits` (the first of equal maxima), or 0 where
/// `alpha` is below [`SEGMENT_ALPHA`] or a logit is not finite.
pub fn pixel_id(logits: impl Iterator<Item = f32>, alpha: f32) -> u32 {
    if alpha < SEGMENT_ALPHA {
        return 0;
    }
    let mut best: Option<(u32, f32)> = None;
    for (k, z) in logits.enumerate() {
        if !z.is_finite() {
            return 0;
        }
        if best.is_none_or(|(_, b)| z > b) {
            best = Some((k as u32, z));
        }
    }
    best.map_or(0, |(k, _)| k)
}

/// Pixel counts of a segmentation against the true ids, accumulated over any number of views.
/// Per class `c` present in the predictions or the truth: `|pred = c ∧ true = c|` and
/// `|pred = c ∨ true = c|`; IoU_c is their ratio, the mean IoU the mean over those classes,
/// background 0 included (as any other id); the pixel accuracy the fraction of pixels with
/// `pred == true`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SegmentationMetrics {
    /// Per id: (intersection, union) pixel counts; every id here has a union ≥ 1.
    pub classes: BTreeMap<u32, (u64, u64)>,
    /// Pixels with `pred == true`.
    pub correct: u64,
    /// All pixels counted.
    pub pixels: u64,
}

impl SegmentationMetrics {
    /// Adds one view's pixels (`pred` and `truth` of equal length, same order).
    pub fn add(&mut self, pred: &[u32], truth: &[u32]) -> Result<()> {
        if pred.len() != truth.len() {
            return Err(Error::InvalidArgument(format!(
                "segmentation metrics: {} predicted ids against {} true ids",
                pred.len(),
                truth.len()
            )));
        }
        for (&p, &t) in pred.iter().zip(truth) {
            if p == t {
                let e = self.classes.entry(p).or_default();
                e.0 += 1;
                e.1 += 1;
                self.correct += 1;
            } else {
                self.classes.entry(p).or_default().1 += 1;
                self.classes.entry(t).or_default().1 += 1;
            }
        }
        self.pixels += pred.len() as u64;
        Ok(())
    }

    /// Adds the counts of `other` (e.g. one more view).
    pub fn merge(&mut self, other: &SegmentationMetrics) {
        for (&c, &(i, u)) in &other.classes {
            let e = self.classes.entry(c).or_default();
            e.0 += i;
            e.1 += u;
        }
        self.correct += other.correct;
        self.pixels += other.pixels;
    }

    /// IoU per present id, in increasing id order.
    pub fn class_iou(&self) -> Vec<(u32, f64)> {
        self.classes.iter().map(|(&c, &(i, u))| (c, i as f64 / u as f64)).collect()
    }

    /// The mean of [`Self::class_iou`] (background 0 included); NaN without pixels.
    pub fn mean_iou(&self) -> f64 {
        let iou = self.class_iou();
        if iou.is_empty() {
            return f64::NAN;
        }
        iou.iter().map(|(_, v)| v).sum::<f64>() / iou.len() as f64
    }

    /// `correct / pixels`; NaN without pixels.
    pub fn pixel_accuracy(&self) -> f64 {
        if self.pixels == 0 {
            f64::NAN
        } else {
            self.correct as f64 / self.pixels as f64
        }
    }
}

/// The [`SegmentationMetrics`] of one array of predicted ids against the true ones (pure host
/// code; an error when the lengths differ).
pub fn segmentation_metrics(pred: &[u32], truth: &[u32]) -> Result<SegmentationMetrics> {
    let mut m = SegmentationMetrics::default();
    m.add(pred, truth)?;
    Ok(m)
}

/// Checks that `scene` can be segmented by `classifier`: it has identity codes as wide as the
/// classifier's input (what [`segment`] checks, before any rendering).
pub fn check_identity(scene: &GaussianScene, classifier: &ClassifierParams) -> Result<()> {
    let spec = scene.extra.iter().find(|a| a.spec.name == IDENTITY).map(|a| a.spec.width).ok_or_else(|| {
        Error::InvalidArgument("the scene has no identity codes (obj_dc_* properties): train with --objects".into())
    })?;
    if spec != classifier.in_channels {
        return Err(Error::InvalidArgument(format!(
            "the scene's identity codes are {spec} wide, the classifier reads {}",
            classifier.in_channels
        )));
    }
    Ok(())
}

/// Per-view and total segmentation metrics of [`evaluate_segmentation`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SegmentationEval {
    /// Each view's name and its own counts.
    pub views: Vec<(String, SegmentationMetrics)>,
    /// The counts summed over all views (the reported mean IoU and pixel accuracy).
    pub total: SegmentationMetrics,
}

/// Segments `scene` from each of `views` ([`segment`]) and compares the ids with the view's
/// object mask (`masks[i]` for `views[i]`, e.g. from
/// [`super::identity::load_view_object_mask`], at the view's resolution).
pub fn evaluate_segmentation(
    ctx: &Arc<Context>,
    renderer: &mut Renderer,
    scene: &GpuScene,
    classifier: &ClassifierParams,
    views: &[&DatasetView],
    masks: &[super::identity::ObjectMask],
) -> Result<SegmentationEval> {
    if views.len() != masks.len() {
        return Err(Error::InvalidArgument(format!("{} views but {} object masks", views.len(), masks.len())));
    }
    let mut out = SegmentationEval::default();
    for (view, mask) in views.iter().zip(masks) {
        let seg = segment(ctx, renderer, scene, &view.camera, classifier)?;
        if (seg.width, seg.height) != (mask.width, mask.height) {
            return Err(Error::InvalidArgument(format!(
                "view {}: segmented {}×{} but the object mask is {}×{}",
                view.name, seg.width, seg.height, mask.width, mask.height
            )));
        }
        let m = segmentation_metrics(&seg.ids, &mask.ids)?;
        out.total.merge(&m);
        out.views.push((view.name.clone(), m));
    }
    Ok(out)
}

/// Segments `scene` (which must have an `identity` attribute as wide as the classifier's
/// input) from `camera`.
pub fn segment(
    ctx: &Arc<Context>,
    renderer: &mut Renderer,
    scene: &GpuScene,
    camera: &Camera,
    classifier: &ClassifierParams,
) -> Result<Segmentation> {
    let (spec, codes) = scene.attributes().find(|(a, _)| a.name == IDENTITY).ok_or_else(|| {
        Error::InvalidArgument("the scene has no identity codes (obj_dc_* properties): train with --objects".into())
    })?;
    if spec.width != classifier.in_channels {
        return Err(Error::InvalidArgument(format!(
            "the scene's identity codes are {} wide, the classifier reads {}",
            spec.width, classifier.in_channels
        )));
    }
    let input = FeatureInput { features: codes, channels: spec.width, background: &[] };
    let options = RenderOptions { background: [0.0; 3], ..RenderOptions::default() };
    let out = renderer.render_features(scene, camera, &options, &input)?;
    let pixels = out.width * out.height;
    let gpu = GpuClassifier::upload(ctx, classifier)?;
    let k = classifier.out_channels as usize;
    let rendered = Buffer::from_slice(ctx, "segment: identity", &out.features)?;
    let logits = Buffer::with_len::<f32>(ctx, "segment: logits", k * pixels as usize)?;
    let decoder = FeatureDecoder::new(ctx)?;
    let mut rec = Recorder::new(ctx)?;
    decoder.record_forward(&mut rec, &gpu, &rendered, &logits, pixels)?;
    rec.submit_and_wait()?;
    let z = logits.download::<f32>(k * pixels as usize)?;
    let p = pixels as usize;
    let ids = (0..p).map(|i| pixel_id((0..k).map(|c| z[c * p + i]), out.alpha[i])).collect();
    Ok(Segmentation { width: out.width, height: out.height, ids })
}

/// The colour of `id` in [`id_colors`]: black for 0, else a hue stepped by the golden angle
/// (neighbouring ids far apart on the colour wheel), saturation 0.65, value 0.95.
pub fn id_color(id: u32) -> [f32; 3] {
    if id == 0 {
        return [0.0; 3];
    }
    let h = (f64::from(id) * 0.618_033_988_749_894_9).fract() * 6.0;
    let (s, v) = (0.65, 0.95);
    let f = h.fract();
    let (p, q, t) = (v * (1.0 - s), v * (1.0 - s * f), v * (1.0 - s * (1.0 - f)));
    let rgb = match h as u32 {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    };
    rgb.map(|c| c as f32)
}

/// Interleaved RGB of `seg`, [`id_color`] per pixel.
pub fn id_colors(seg: &Segmentation) -> Vec<f32> {
    seg.ids.iter().flat_map(|&id| id_color(id)).collect()
}

/// Writes `seg`'s ids as an 8-bit grey PNG (value = id), atomically. Ids above 255 are an error.
pub fn save_ids_png(path: &std::path::Path, seg: &Segmentation) -> Result<()> {
    let bytes: Vec<u8> =
        seg.ids.iter().map(|&id| u8::try_from(id)).collect::<std::result::Result<_, _>>().map_err(|_| {
            Error::InvalidArgument(format!("{}: object ids above 255 do not fit an 8-bit PNG", path.display()))
        })?;
    let mut png_bytes = Vec::new();
    {
        let mut enc = png::Encoder::new(&mut png_bytes, seg.width, seg.height);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Eight);
        let encode = |e: png::EncodingError| Error::Format { path: path.to_path_buf(), reason: e.to_string() };
        let mut w = enc.write_header().map_err(encode)?;
        w.write_image_data(&bytes).map_err(encode)?;
    }
    crate::io::write_atomic(path, |w| std::io::Write::write_all(w, &png_bytes))
}

/// The ids of a PNG written by [`save_ids_png`] (`(width, height, ids)`; panics on a bad file:
/// for tests).
#[doc(hidden)]
pub fn read_ids_for_test(path: &std::path::Path) -> (u32, u32, Vec<u32>) {
    let (w, h, raw) = super::identity::read_id_png(path).expect("an ids PNG");
    (w, h, raw.into_iter().map(u32::from).collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn argmax_alpha_and_ties() {
        assert_eq!(pixel_id([0.1, 0.7, 0.3].into_iter(), 0.9), 1);
        assert_eq!(pixel_id([0.1, 0.7, 0.3].into_iter(), 0.4), 0, "below alpha 0.5");
        assert_eq!(pixel_id([0.5, 0.5, 0.5].into_iter(), 1.0), 0, "ties: the lowest id");
        assert_eq!(pixel_id([0.2, f32::NAN].into_iter(), 1.0), 0, "non-finite logits");
        assert_eq!(id_color(0), [0.0; 3]);
        let colors: Vec<[f32; 3]> = (1..=256).map(id_color).collect();
        for (i, a) in colors.iter().enumerate() {
            assert!(a.iter().all(|c| (0.0..=1.0).contains(c)));
            if let Some(b) = colors.get(i + 1) {
                assert_ne!(a, b, "neighbouring ids {} and {} share a colour", i + 1, i + 2);
            }
        }
    }
}
