//! Body parts of an avatar (`avatar::part`, issue 12 item 6) on the Khronos "Rigged Figure"
//! (© 2017 Cesium, CC BY 4.0, unmodified; ../shared/data/gltf-rigged-figure/README.md): `--part`
//! specs, their joints (named ones and their descendants; `hands` by the joints' names), the
//! part's template triangles, its pixel box in a posed frame (every skinned part vertex
//! inside), the box's weights; and the weighted L1 term (`kernels::WeightedL1`) against f64 on
//! random images: loss and the gradient added to a poisoned-random one, zero weights adding
//! nothing, NaN reaching the loss, bits run to run, bad arguments.

mod common;

use common::Gen;
use vksplat::avatar::part::box_weights;
use vksplat::avatar::{BodyPart, PartSpec};
use vksplat::camera::Camera;
use vksplat::kernels::WeightedL1;
use vksplat::rig::Rig;
use vksplat::vk::{Buffer, Recorder};

const FIGURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/gltf-rigged-figure/RiggedFigure.gltf");

#[test]
fn part_specs_resolve_to_joints_triangles_and_boxes() {
    let spec: PartSpec = "hands=arm_joint_L_2, arm_joint_R_3".parse().expect("spec");
    assert_eq!(spec.name, "hands");
    assert_eq!(spec.joints.as_deref(), Some(&["arm_joint_L_2".to_string(), "arm_joint_R_3".to_string()][..]));
    assert_eq!("hands".parse::<PartSpec>().expect("default").joints, None);
    for bad in ["", "=a", "hands=", "hands=a,,b", "my part=a"] {
        assert!(bad.parse::<PartSpec>().is_err(), "{bad:?} parsed");
    }
    let mut rig = Rig::load_gltf(FIGURE).expect("rig");
    let index = |rig: &Rig, n: &str| rig.joints.iter().position(|j| j.name == n).expect(n);
    let part = BodyPart::resolve(&rig, &spec).expect("resolve");
    // arm_joint_L_2 brings arm_joint_L_3 below it.
    for j in ["arm_joint_L_2", "arm_joint_L_3", "arm_joint_R_3"] {
        assert!(part.contains(index(&rig, j) as u32), "{j} not in {:?}", part.joints);
    }
    assert!(!part.contains(index(&rig, "arm_joint_R_2") as u32), "arm_joint_R_2 is above the part");
    assert_eq!(part.joints.len(), 3);
    // The figure has no joint named like a hand: the default asks for names, listing them.
    let err = BodyPart::resolve(&rig, &"hands".parse().expect("spec")).expect_err("no hands").to_string();
    assert!(err.contains("name them") && err.contains("arm_joint_L_3"), "{err}");
    let err = BodyPart::resolve(&rig, &"hands=wrist_L".parse().expect("spec")).expect_err("unknown").to_string();
    assert!(err.contains("wrist_L"), "{err}");
    assert!(BodyPart::resolve(&rig, &"feet".parse().expect("spec")).is_err(), "only hands has a default");
    // Named like hands: found by name, with their descendants.
    let (l2, r3) = (index(&rig, "arm_joint_L_2"), index(&rig, "arm_joint_R_3"));
    rig.joints[l2].name = "LeftHand".into();
    rig.joints[r3].name = "right_wrist".into();
    let hands = BodyPart::resolve(&rig, &"hands".parse().expect("spec")).expect("hands");
    assert_eq!(hands.joints, part.joints);

    // The part's triangles: all three vertices skinned mostly to its joints.
    let mesh = rig.mesh.as_ref().expect("mesh");
    let sub = part.mesh(mesh).expect("part triangles");
    let member = part.members(&mesh.joints, &mesh.weights);
    assert!(!sub.indices.is_empty() && sub.indices.len() < mesh.indices.len());
    assert!(sub.indices.iter().all(|&v| member[v as usize]));
    // Its box in a posed frame holds every skinned part vertex; weights inside and out.
    let local = rig.local_pose(0, 0.7).expect("pose");
    let skin = rig.skin_matrices_world(&rig.world_matrices(&local));
    let f = Camera::focal_from_fov(50f32.to_radians(), 96);
    let cam = Camera::look_at(
        96,
        80,
        f,
        f,
        glam::Vec3::new(0.3, 1.0, 4.5),
        glam::Vec3::new(0.0, 0.9, 0.0),
        glam::Vec3::NEG_Y,
    );
    let b = part.pixel_box(mesh, &skin, &cam).expect("in view");
    assert!(b[0] < b[2] && b[1] < b[3] && b[2] <= 96 && b[3] <= 80, "{b:?}");
    let posed = vksplat::rig::skin_positions_f64(mesh, &skin);
    for (p, _) in posed.iter().zip(&member).filter(|(_, &m)| m) {
        let q = cam.world_to_camera.transform_point3(glam::Vec3::new(p[0] as f32, p[1] as f32, p[2] as f32));
        if let Some([u, v]) = cam.project_f64(q.to_array().map(f64::from)) {
            let inside = u >= f64::from(b[0]) && u <= f64::from(b[2]) && v >= f64::from(b[1]) && v <= f64::from(b[3]);
            let in_image = u >= 0.0 && v >= 0.0 && u < 96.0 && v < 80.0;
            assert!(inside || !in_image, "part vertex at ({u}, {v}) outside its box {b:?}");
        }
    }
    let away = Camera::look_at(
        96,
        80,
        f,
        f,
        glam::Vec3::new(0.0, 1.0, 4.5),
        glam::Vec3::new(0.0, 1.0, 9.0),
        glam::Vec3::NEG_Y,
    );
    assert_eq!(part.pixel_box(mesh, &skin, &away), None, "a camera looking away");
    let mut w = vec![f32::NAN; 96 * 80];
    box_weights(96, 80, Some(b), 3.0, 0.5, &mut w);
    for (i, &v) in w.iter().enumerate() {
        let (x, y) = ((i % 96) as u32, (i / 96) as u32);
        let inside = x >= b[0] && x < b[2] && y >= b[1] && y < b[3];
        assert_eq!(v, if inside { 3.0 } else { 0.5 }, "pixel ({x}, {y})");
    }
}

struct L1Run {
    loss: [f32; 2],
    grad: Vec<f32>,
}

fn run_l1(wl: &WeightedL1, rendered: &[f32], target: &[f32], weights: &[f32], lambda: f32, grad_in: &[f32]) -> L1Run {
    let ctx = common::ctx();
    let pixels = weights.len() as u32;
    let partials = wl.partials(&ctx, pixels).expect("partials");
    let r = Buffer::from_slice(&ctx, "r", rendered).expect("r");
    let t = Buffer::from_slice(&ctx, "t", target).expect("t");
    let w = Buffer::from_slice(&ctx, "w", weights).expect("w");
    let g = Buffer::from_slice(&ctx, "g", grad_in).expect("g");
    let out = Buffer::from_slice(&ctx, "out", &[f32::NAN; 2]).expect("out");
    let mut rec = Recorder::new(&ctx).expect("rec");
    wl.record(&mut rec, &r, &t, &w, pixels, lambda, &partials, &g, &out).expect("record");
    rec.submit_and_wait().expect("submit");
    let v = out.download::<f32>(2).expect("out");
    L1Run { loss: [v[0], v[1]], grad: g.download::<f32>(grad_in.len()).expect("grad") }
}

#[test]
fn weighted_l1_matches_f64() {
    let ctx = common::ctx();
    let mut rng = common::Rng::for_test("weighted_l1_matches_f64");
    let mut g = Gen(&mut rng);
    let wl = WeightedL1::new(&ctx).expect("pass");
    for pixels in [1usize, 2, 43, 1000, 4099] {
        let n = 3 * pixels;
        let rendered: Vec<f32> = (0..n).map(|_| g.range(-0.2, 1.2)).collect();
        let mut target: Vec<f32> = (0..n).map(|_| g.range(0.0, 1.0)).collect();
        target[0] = rendered[0]; // a zero difference: sign 0
        let weights: Vec<f32> = (0..pixels).map(|_| if g.unit() < 0.5 { 0.0 } else { g.range(0.0, 5.0) }).collect();
        let grad_in: Vec<f32> = (0..n).map(|_| g.range(-1.0, 1.0)).collect();
        let lambda = g.range(0.1, 2.0);
        let got = run_l1(&wl, &rendered, &target, &weights, lambda, &grad_in);
        let mut sum = 0.0f64;
        for e in 0..n {
            let (d, w) = (f64::from(rendered[e]) - f64::from(target[e]), f64::from(weights[e / 3]));
            sum += w * d.abs();
            let add = if w == 0.0 { 0.0 } else { f64::from(lambda) / n as f64 * w * d.signum() * f64::from(d != 0.0) };
            let want = f64::from(grad_in[e]) + add;
            if w == 0.0 {
                assert_eq!(got.grad[e].to_bits(), grad_in[e].to_bits(), "{pixels} px: element {e} of weight 0 changed");
            }
            assert!(
                (f64::from(got.grad[e]) - want).abs() <= 1e-6,
                "{pixels} px: gradient {e}: {} vs {want}",
                got.grad[e]
            );
        }
        let l = sum / n as f64;
        assert!((f64::from(got.loss[1]) - l).abs() <= 1e-5 * l.max(1e-3), "{pixels} px: loss {} vs {l}", got.loss[1]);
        assert!((f64::from(got.loss[0]) - f64::from(lambda) * l).abs() <= 1e-5 * l.max(1e-3) * 2.0);
        let again = run_l1(&wl, &rendered, &target, &weights, lambda, &grad_in);
        assert_eq!(got.loss.map(f32::to_bits), again.loss.map(f32::to_bits), "bits run to run");
    }
    // NaN in the render reaches the loss; bad arguments are errors.
    let mut rendered = vec![0.5f32; 30];
    rendered[7] = f32::NAN;
    let nan = run_l1(&wl, &rendered, &[0.25; 30], &[1.0; 10], 1.0, &[0.0; 30]);
    assert!(!nan.loss[1].is_finite(), "NaN render gave {:?}", nan.loss);
    let b = Buffer::from_slice(&ctx, "b", &[0.0f32; 30]).expect("b");
    let p = wl.partials(&ctx, 10).expect("partials");
    let mut rec = Recorder::new(&ctx).expect("rec");
    assert!(wl.record(&mut rec, &b, &b, &b, 11, 1.0, &p, &b, &b).is_err(), "more pixels than the buffers");
    assert!(wl.record(&mut rec, &b, &b, &b, 0, 1.0, &p, &b, &b).is_err(), "no pixel");
    assert!(wl.record(&mut rec, &b, &b, &b, 10, f32::NAN, &p, &b, &b).is_err(), "NaN weight");
    drop(rec);
    common::assert_validation_clean(&ctx);
}
