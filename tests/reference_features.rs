//! The f64 reference feature renderer (`vksplat::reference::features`) against the colour
//! reference it shares its blend walk with, for 3DGS and 2DGS.

mod common;

use common::{Gen, Rng};
use glam::Vec3;
use vksplat::attributes::AttributeSpec;
use vksplat::camera::Camera;
use vksplat::reference::{self, FeatureImage};
use vksplat::scene::{sh_coeffs, GaussianScene};

fn random_camera(g: &mut Gen, width: u32, height: u32) -> Camera {
    let theta = g.range(0.0, std::f32::consts::TAU);
    let phi = g.range(-1.0, 1.0);
    let dist = g.range(3.0, 5.0);
    let eye = Vec3::new(phi.cos() * theta.cos(), phi.sin(), phi.cos() * theta.sin()) * dist;
    let fx = Camera::focal_from_fov(g.range(0.7, 1.4), width);
    let fy = fx * g.range(0.9, 1.1);
    Camera::look_at(width, height, fx, fy, eye, Vec3::ZERO, Vec3::Y)
}

/// `n` Gaussians around the origin; about one in eight is awkward (tiny, huge, non-finite).
fn random_scene(g: &mut Gen, n: usize, degree: u32) -> GaussianScene {
    let mut s = GaussianScene { sh_degree: degree, ..GaussianScene::default() };
    let k = sh_coeffs(degree);
    for _ in 0..n {
        let awkward = g.below(8);
        let mut log_scale = [0.0f32; 3].map(|_| g.range((0.02f32).ln(), (0.4f32).ln()));
        match awkward {
            0 => log_scale = log_scale.map(|_| g.range(-9.0, -6.0)),
            1 => log_scale = log_scale.map(|_| g.range(0.3, 1.5)),
            _ => {}
        }
        s.means.push([g.range(-1.2, 1.2), g.range(-1.2, 1.2), g.range(-1.2, 1.2)]);
        s.log_scales.push(log_scale);
        s.quats.push([g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0), g.range(-1.0, 1.0)]);
        s.opacity_logits.push(if awkward == 2 { f32::NAN } else { g.range(-3.0, 5.0) });
        s.sh.extend((0..3 * k).map(|j| if j < 3 { g.range(-2.2, 2.2) } else { g.range(-0.5, 0.5) }));
    }
    s
}

/// Random scenes and cameras of the sizes that matter (tile borders, a single pixel row).
fn cases(rng: &mut Rng) -> Vec<(GaussianScene, Camera, u32)> {
    let mut g = Gen(rng);
    let mut out = Vec::new();
    for (w, h, n, degree) in [(37u32, 29u32, 60usize, 0u32), (64, 48, 200, 2), (50, 33, 120, 3), (17, 1, 40, 1)] {
        let cam = random_camera(&mut g, w, h);
        out.push((random_scene(&mut g, n, degree), cam, degree));
    }
    out
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// The colour image's channel `c` as a plane (the feature layout).
fn rgb_plane(rgb: &[[f64; 3]], c: usize) -> Vec<f64> {
    rgb.iter().map(|p| p[c]).collect()
}

fn check_rgb_equals_features(rgb: &[[f64; 3]], f: &FeatureImage, what: &str) {
    assert_eq!(f.channels, 3);
    for c in 0..3 {
        assert_eq!(bits(&rgb_plane(rgb, c)), bits(f.channel(c as u32)), "{what}: channel {c} differs from the colour");
    }
}

#[test]
fn colour_features_render_the_rgb_reference_exactly() {
    let mut rng = Rng::for_test("features_rgb");
    let bg = [0.1, 0.7, 0.3];
    for (k, (scene, cam, degree)) in cases(&mut rng).into_iter().enumerate() {
        // 3DGS: the features are the projection's clamped SH colours.
        let projected = reference::project(&scene, &cam, degree).unwrap();
        let colours: Vec<f64> = projected.iter().flat_map(|p| p.color).collect();
        let img = reference::rasterize(&projected, cam.width, cam.height, bg, 16);
        let f = reference::render_features(&scene, &cam, &colours, 3, &bg, degree).unwrap();
        check_rgb_equals_features(&img.rgb, &f, &format!("3dgs case {k}"));
        assert_eq!(bits(&f.final_t), bits(&img.final_t), "3dgs case {k}: final T");
        let covered = img.alpha.iter().filter(|&&a| a > 0.05).count();
        assert!(covered * 10 >= img.alpha.len() || cam.height == 1, "3dgs case {k}: only {covered} pixels covered");
        // 2DGS: the same scene as surfels.
        let surfels = reference::surfels_from_3dgs(&scene);
        let sp = reference::project_surfels(&surfels, &cam, degree).unwrap();
        let colours: Vec<f64> = sp.iter().flat_map(|p| p.color).collect();
        let simg = reference::render_surfels(&surfels, &cam, bg, degree).unwrap();
        let sf = reference::render_surfel_features(&surfels, &cam, &colours, 3, &bg, degree).unwrap();
        check_rgb_equals_features(&simg.rgb, &sf, &format!("2dgs case {k}"));
        assert_eq!(bits(&sf.final_t), bits(&simg.final_t), "2dgs case {k}: final T");
        let covered = simg.alpha.iter().filter(|&&a| a > 0.05).count();
        assert!(covered * 10 >= simg.alpha.len() || cam.height == 1, "2dgs case {k}: only {covered} pixels covered");
    }
}

#[test]
fn ones_render_alpha() {
    let mut rng = Rng::for_test("features_alpha");
    for (k, (scene, cam, degree)) in cases(&mut rng).into_iter().enumerate() {
        let ones = vec![1.0; scene.len()];
        let img = reference::render(&scene, &cam, [0.0; 3], degree).unwrap();
        let f = reference::render_features(&scene, &cam, &ones, 1, &[], degree).unwrap();
        let surfels = reference::surfels_from_3dgs(&scene);
        let simg = reference::render_surfels(&surfels, &cam, [0.0; 3], degree).unwrap();
        let sf = reference::render_surfel_features(&surfels, &cam, &ones, 1, &[0.0], degree).unwrap();
        // Σ wᵢ = 1 − T_final up to rounding; with background 1 every pixel is 1.
        let f1 = reference::render_features(&scene, &cam, &ones, 1, &[1.0], degree).unwrap();
        let mut worst: f64 = 0.0;
        for i in 0..img.alpha.len() {
            worst = worst.max((f.data[i] - img.alpha[i]).abs());
            worst = worst.max((sf.data[i] - simg.alpha[i]).abs());
            worst = worst.max((f1.data[i] - 1.0).abs());
        }
        assert!(worst < 1e-12, "case {k}: |Σw − alpha| up to {worst:e}");
    }
}

#[test]
fn any_channel_count_is_finite_and_channels_are_independent() {
    let mut rng = Rng::for_test("features_channels");
    let all = cases(&mut rng);
    let mut g = Gen(&mut rng);
    for (k, (scene, cam, degree)) in all.into_iter().enumerate() {
        let n = scene.len();
        let surfels = reference::surfels_from_3dgs(&scene);
        let projected = reference::project(&scene, &cam, degree).unwrap();
        let sp = reference::project_surfels(&surfels, &cam, degree).unwrap();
        for channels in [1u32, 5, 33] {
            let c = channels as usize;
            // Culled Gaussians get NaN features: they must not reach any pixel.
            let features: Vec<f64> = (0..n * c)
                .map(|e| {
                    if projected[e / c].visible || sp[e / c].visible {
                        f64::from(g.range(-3.0, 3.0))
                    } else {
                        f64::NAN
                    }
                })
                .collect();
            let bg: Vec<f64> = (0..c).map(|_| f64::from(g.range(-1.0, 1.0))).collect();
            let f = reference::render_features(&scene, &cam, &features, channels, &bg, degree).unwrap();
            let sf = reference::render_surfel_features(&surfels, &cam, &features, channels, &bg, degree).unwrap();
            for (kind, img) in [("3dgs", &f), ("2dgs", &sf)] {
                assert_eq!(img.data.len(), c * (cam.width * cam.height) as usize);
                assert!(img.data.iter().all(|v| v.is_finite()), "case {k} {kind} C={channels}: non-finite value");
            }
            // Channel j of the C-channel render is the 1-channel render of column j, bit for bit.
            for j in [0, c / 2, c - 1] {
                let column: Vec<f64> = (0..n).map(|i| features[i * c + j]).collect();
                let one = reference::render_features(&scene, &cam, &column, 1, &bg[j..=j], degree).unwrap();
                assert_eq!(bits(one.channel(0)), bits(f.channel(j as u32)), "case {k} C={channels}: channel {j}");
                let one = reference::render_surfel_features(&surfels, &cam, &column, 1, &bg[j..=j], degree).unwrap();
                assert_eq!(bits(one.channel(0)), bits(sf.channel(j as u32)), "case {k} 2dgs C={channels}: channel {j}");
            }
            // The layout: element (c, y, x) at c·W·H + y·W + x.
            let (x, y) = (cam.width - 1, cam.height / 2);
            assert_eq!(
                f.index(channels - 1, x, y),
                ((c - 1) * cam.height as usize + y as usize) * cam.width as usize + x as usize
            );
            assert_eq!(f.pixel(x, y)[c - 1], f.data[f.index(channels - 1, x, y)]);
        }
    }
}

#[test]
fn scene_features_and_bad_arguments() {
    let mut rng = Rng::for_test("features_args");
    let (mut scene, cam, degree) = cases(&mut rng).remove(0);
    assert!(reference::scene_features(&scene).is_err(), "no features attribute");
    let n = scene.len();
    let values: Vec<f32> = (0..n * 4).map(|e| (e % 7) as f32 * 0.25).collect();
    scene.add_attribute(AttributeSpec::features(4), values.clone()).unwrap();
    let (features, channels) = reference::scene_features(&scene).unwrap();
    assert_eq!(channels, 4);
    assert_eq!(features, values.iter().map(|&v| f64::from(v)).collect::<Vec<_>>());
    assert_eq!(scene.attribute("features").unwrap(), values.as_slice());
    let f = reference::render_features(&scene, &cam, &features, channels, &[], degree).unwrap();
    assert_eq!((f.channels, f.width, f.height), (4, cam.width, cam.height));
    let bad = |r: vksplat::Result<FeatureImage>| assert!(matches!(r, Err(vksplat::Error::InvalidArgument(_))));
    bad(reference::render_features(&scene, &cam, &features, 0, &[], degree));
    bad(reference::render_features(&scene, &cam, &features[1..], 4, &[], degree));
    bad(reference::render_features(&scene, &cam, &features, 3, &[], degree));
    bad(reference::render_features(&scene, &cam, &features, 4, &[0.0; 3], degree));
    bad(reference::render_surfel_features(&scene, &cam, &features, 4, &[0.0; 5], degree));
    // An empty scene renders the background.
    let empty = GaussianScene { sh_degree: 0, ..GaussianScene::default() };
    let f = reference::render_features(&empty, &cam, &[], 2, &[0.25, -1.0], 0).unwrap();
    assert!(f.channel(0).iter().all(|&v| v == 0.25) && f.channel(1).iter().all(|&v| v == -1.0));
}
