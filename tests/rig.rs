//! glTF skinned-rig loading and the CPU linear-blend-skinning reference (no Vulkan device).
//!
//! Model: RiggedFigure, Khronos glTF sample models, CC-BY 4.0: "Rigged Figure" © 2017 Cesium
//! ("Donated by Cesium for glTF testing"), licensed CC BY 4.0
//! (https://creativecommons.org/licenses/by/4.0/), from KhronosGroup/glTF-Sample-Models,
//! unmodified (../shared/data/gltf-rigged-figure/README.md).

use glam::{Mat4, Quat, Vec3, Vec4};
use vksplat::rig::{skin_positions_f64, Animation, Channel, Interpolation, Joint, Property, Rig, Trs};

const FIGURE: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data/gltf-rigged-figure/RiggedFigure.gltf");

fn figure() -> Rig {
    Rig::load_gltf(FIGURE).unwrap()
}

fn max_abs(m: Mat4) -> f32 {
    m.to_cols_array().iter().fold(0.0, |a, x| a.max(x.abs()))
}

#[test]
fn loads_the_rigged_figure() {
    let rig = figure();
    assert_eq!(rig.joints.len(), 19);
    assert_eq!(rig.inverse_bind.len(), 19);
    assert!(rig.joints.iter().all(|j| !j.name.is_empty()));
    assert_eq!(rig.joints[0].name, "torso_joint_1");
    // A tree: parents in range, every ancestor walk ends at the one root within 19 steps.
    let n = rig.joints.len();
    for (i, j) in rig.joints.iter().enumerate() {
        let (mut a, mut steps) = (j.parent, 0);
        while let Some(p) = a {
            assert!(p < n && p != i, "joint {i}: parent {p}");
            steps += 1;
            assert!(steps <= n, "joint {i}: cycle");
            a = rig.joints[p].parent;
        }
    }
    assert_eq!(rig.joints.iter().filter(|j| j.parent.is_none()).count(), 1);
    // The root sits under the non-joint nodes Z_UP (a rotation from Z-up to Y-up) and Armature
    // (identity); the mesh node Proxy is a child of Z_UP.
    let z_up = Mat4::from_cols_array(&[1., 0., 0., 0., 0., 0., -1., 0., 0., 1., 0., 0., 0., 0., 0., 1.]);
    assert!(max_abs(rig.joints[0].parent_offset - z_up) < 1e-7);
    assert!(max_abs(rig.mesh_node_world - z_up) < 1e-7);

    let mesh = rig.mesh.as_ref().unwrap();
    assert_eq!(mesh.positions.len(), 370);
    assert_eq!(mesh.indices.len(), 768);
    assert!(mesh.indices.iter().all(|&i| i < 370));
    assert_eq!(mesh.normals.as_ref().map(Vec::len), Some(370));
    assert_eq!((mesh.joints.len(), mesh.weights.len()), (370, 370));
    for (v, w) in mesh.weights.iter().enumerate() {
        assert!((w.iter().sum::<f32>() - 1.0).abs() < 1e-5, "vertex {v}: {w:?}");
    }
    assert!(mesh.joints.iter().flatten().all(|&j| (j as usize) < n));

    assert_eq!(rig.animations.len(), 1);
    let anim = &rig.animations[0];
    assert_eq!(anim.channels.len(), 57);
    assert!(anim.duration > 0.0);
    assert_eq!(anim.duration, 1.25);
    assert!(anim.channels.iter().all(|c| c.interpolation == Interpolation::Linear));
    assert_eq!(rig.keyframe_times(0), vec![0.0, 1.25]);
    assert!(rig.keyframe_times(1).is_empty());
}

#[test]
fn bind_pose_reproduces_the_mesh() {
    let rig = figure();
    let mesh = rig.mesh.as_ref().unwrap();
    let world = rig.world_matrices(&rig.bind_pose());
    // In this file the rest pose is the bind pose: world_j · inverse_bind_j equals the mesh
    // node's world transform (Z_UP) for every joint, so the glTF joint matrices are identities
    // and skinning at rest gives back the stored positions (in the mesh node's space).
    for (j, m) in rig.skin_matrices_world(&world).iter().enumerate() {
        assert!(max_abs(*m - rig.mesh_node_world) < 1e-5, "joint {j}: {m:?}");
    }
    let skinned = skin_positions_f64(mesh, &rig.skin_matrices(&world));
    for (v, (s, p)) in skinned.iter().zip(&mesh.positions).enumerate() {
        let err = (0..3).map(|k| (s[k] - p[k] as f64).abs()).fold(0.0, f64::max);
        assert!(err < 1e-4, "vertex {v}: {s:?} vs {p:?}");
    }
    // World-space skinning is the mesh node's transform applied to the positions.
    let skinned_world = skin_positions_f64(mesh, &rig.skin_matrices_world(&world));
    for (s, p) in skinned_world.iter().zip(&mesh.positions) {
        let expect = rig.mesh_node_world.transform_point3(Vec3::from_array(*p));
        assert!((0..3).all(|k| (s[k] - expect[k] as f64).abs() < 1e-4));
    }
}

#[test]
fn keyframes_skin_to_finite_bounded_poses() {
    let rig = figure();
    let mesh = rig.mesh.as_ref().unwrap();
    let (mut lo, mut hi) = ([f64::MAX; 3], [f64::MIN; 3]);
    for p in &mesh.positions {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k] as f64);
            hi[k] = hi[k].max(p[k] as f64);
        }
    }
    let size = (0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max);
    let mut moved = 0.0f64;
    let times = rig.keyframe_times(0);
    assert!(!times.is_empty());
    for &t in &times {
        let world = rig.world_matrices(&rig.local_pose(0, t).unwrap());
        let skinned = skin_positions_f64(mesh, &rig.skin_matrices(&world));
        for (s, p) in skinned.iter().zip(&mesh.positions) {
            for k in 0..3 {
                assert!(s[k].is_finite(), "t {t}: {s:?}");
                let centre = (lo[k] + hi[k]) / 2.0;
                assert!((s[k] - centre).abs() <= 1.5 * size, "t {t}: {s:?} outside 3x the rest box");
                moved = moved.max((s[k] - p[k] as f64).abs());
            }
        }
    }
    // The clip starts in a pose away from rest (it ends at rest).
    assert!(moved > 0.05, "largest displacement {moved}");
}

#[test]
fn linear_sampling_interpolates_and_clamps() {
    let rig = figure();
    let anim = &rig.animations[0];
    let key = |c: &Channel, i: usize| Vec4::from_array(c.values[i]);
    // The rotation channel that turns most between its two keys.
    let angle = |c: &&Channel| key(c, 0).dot(key(c, 1)).abs();
    let rot =
        anim.channels.iter().filter(|c| c.property == Property::Rotation).min_by(|a, b| angle(a).total_cmp(&angle(b)));
    let rot = rot.unwrap();
    assert!(angle(&rot) < 0.99, "a rotation that turns");
    let (t0, t1) = (rot.times[0], rot.times[1]);
    let mid = rig.local_pose(0, (t0 + t1) / 2.0).unwrap()[rot.joint].rotation;
    // Halfway along the shortest arc: the normalised sum of the keys (the second flipped to the
    // first's hemisphere).
    let (q0, mut q1) = (key(rot, 0).normalize(), key(rot, 1).normalize());
    if q0.dot(q1) < 0.0 {
        q1 = -q1;
    }
    let expect = Quat::from_vec4((q0 + q1).normalize());
    assert!(mid.dot(expect).abs() > 1.0 - 1e-6, "{mid:?} vs {expect:?}");
    assert!((mid.length() - 1.0).abs() < 1e-6);

    let tr = anim.channels.iter().find(|c| c.property == Property::Translation).unwrap();
    let mid = rig.local_pose(0, (tr.times[0] + tr.times[1]) / 2.0).unwrap()[tr.joint].translation;
    let expect = ((key(tr, 0) + key(tr, 1)) / 2.0).truncate();
    assert!((mid - expect).abs().max_element() < 1e-6);

    // Before the first key and after the last, the pose is the end key's.
    assert_eq!(rig.local_pose(0, -3.0).unwrap(), rig.local_pose(0, t0).unwrap());
    assert_eq!(rig.local_pose(0, 100.0).unwrap(), rig.local_pose(0, t1).unwrap());
    let at0 = rig.local_pose(0, -3.0).unwrap()[rot.joint].rotation;
    assert!(at0.dot(Quat::from_vec4(q0)).abs() > 1.0 - 1e-6);

    assert!(rig.local_pose(1, 0.0).is_err());
    assert!(rig.local_pose(0, f32::NAN).is_err());
}

/// A one-joint rig whose single translation channel has keys at 0 and 2 s.
fn one_channel_rig(interpolation: Interpolation, values: Vec<[f32; 4]>) -> Rig {
    let rest = Trs { translation: Vec3::ZERO, rotation: Quat::IDENTITY, scale: Vec3::ONE };
    let joint = Joint { name: "j".into(), parent: None, rest, parent_offset: Mat4::IDENTITY };
    let channel = Channel { joint: 0, property: Property::Translation, interpolation, times: vec![0.0, 2.0], values };
    let animations = vec![Animation { name: "a".into(), channels: vec![channel], duration: 2.0 }];
    Rig {
        joints: vec![joint],
        inverse_bind: vec![Mat4::IDENTITY],
        mesh: None,
        mesh_node_world: Mat4::IDENTITY,
        animations,
    }
}

#[test]
fn step_and_cubic_spline_sampling() {
    let x = |rig: &Rig, t: f32| rig.local_pose(0, t).unwrap()[0].translation.x;
    let step = one_channel_rig(Interpolation::Step, vec![[1.0, 0.0, 0.0, 0.0], [3.0, 0.0, 0.0, 0.0]]);
    assert_eq!((x(&step, 0.0), x(&step, 1.9), x(&step, 2.0)), (1.0, 1.0, 3.0));
    // Hermite from 1 to 3 over 2 s: tangents equal to the slope (1 per s) give the straight line;
    // zero tangents give the smoothstep 1 + 2 (3s² - 2s³).
    let cubic = |tangent: f32| {
        let k = |v: f32| [[tangent, 0.0, 0.0, 0.0], [v, 0.0, 0.0, 0.0], [tangent, 0.0, 0.0, 0.0]];
        one_channel_rig(Interpolation::CubicSpline, [k(1.0), k(3.0)].concat())
    };
    let (line, smooth) = (cubic(1.0), cubic(0.0));
    for t in [0.0f32, 0.3, 1.0, 1.5, 2.0] {
        assert!((x(&line, t) - (1.0 + t)).abs() < 1e-6, "t {t}");
        let s = t / 2.0;
        assert!((x(&smooth, t) - (1.0 + 2.0 * (3.0 * s * s - 2.0 * s * s * s))).abs() < 1e-6, "t {t}");
    }
}

fn temp_file(name: &str, bytes: &[u8]) -> std::path::PathBuf {
    let path = std::env::temp_dir().join(format!("vksplat-rig-{}-{name}", std::process::id()));
    std::fs::write(&path, bytes).unwrap();
    path
}

fn assert_err_names_path(path: &std::path::Path, needle: &str) {
    let err = Rig::load_gltf(path).err().unwrap_or_else(|| panic!("{} loaded", path.display())).to_string();
    assert!(err.contains(&path.display().to_string()), "{err}");
    assert!(err.contains(needle), "{err} lacks {needle:?}");
    let _ = std::fs::remove_file(path);
    let _ = std::fs::remove_file(path.with_extension("bin"));
}

#[test]
fn bad_files_are_errors_naming_the_path() {
    let mut state = 0x2545_f491_4f6c_dd1du64;
    let garbage: Vec<u8> = (0..4096)
        .map(|_| {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state as u8
        })
        .collect();
    assert_err_names_path(&temp_file("garbled.gltf", &garbage), "not a valid glTF");
    let no_skin = r#"{"asset":{"version":"2.0"},"nodes":[{}],"scenes":[{"nodes":[0]}]}"#;
    assert_err_names_path(&temp_file("noskin.gltf", no_skin.as_bytes()), "no skin");
    let missing = std::env::temp_dir().join("vksplat-rig-does-not-exist.gltf");
    assert_err_names_path(&missing, "");
    let missing_buffer = r#"{"asset":{"version":"2.0"},"buffers":[{"uri":"vksplat-rig-none.bin","byteLength":4}]}"#;
    assert_err_names_path(&temp_file("nobuffer.gltf", missing_buffer.as_bytes()), "vksplat-rig-none.bin");
}

/// A one-triangle skinned glTF with an external buffer: 3 positions, JOINTS_0 (u8) and weights.
fn tiny_skinned(name: &str, joint: u8, weights: [f32; 4]) -> std::path::PathBuf {
    let mut bin = Vec::new();
    for p in [[0.0f32, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]] {
        bin.extend(p.iter().flat_map(|x| x.to_le_bytes()));
    }
    for _ in 0..3 {
        bin.extend([joint, 0, 0, 0]);
    }
    for _ in 0..3 {
        bin.extend(weights.iter().flat_map(|x| x.to_le_bytes()));
    }
    let bin_name = format!("vksplat-rig-{}-{name}.bin", std::process::id());
    temp_file(&format!("{name}.bin"), &bin);
    let json = format!(
        r#"{{"asset":{{"version":"2.0"}},
        "nodes":[{{"name":"root"}},{{"mesh":0,"skin":0}}],
        "skins":[{{"joints":[0]}}],
        "meshes":[{{"primitives":[{{"attributes":{{"POSITION":0,"JOINTS_0":1,"WEIGHTS_0":2}}}}]}}],
        "buffers":[{{"uri":"{bin_name}","byteLength":{len}}}],
        "bufferViews":[{{"buffer":0,"byteOffset":0,"byteLength":36}},{{"buffer":0,"byteOffset":36,"byteLength":12}},
                       {{"buffer":0,"byteOffset":48,"byteLength":48}}],
        "accessors":[{{"bufferView":0,"componentType":5126,"count":3,"type":"VEC3","min":[0,0,0],"max":[1,1,0]}},
                     {{"bufferView":1,"componentType":5121,"count":3,"type":"VEC4"}},
                     {{"bufferView":2,"componentType":5126,"count":3,"type":"VEC4"}}]}}"#,
        len = bin.len()
    );
    temp_file(&format!("{name}.gltf"), json.as_bytes())
}

#[test]
fn bad_skin_data_is_an_error() {
    let path = tiny_skinned("ok", 0, [2.0, 0.0, 0.0, 0.0]);
    let ok = Rig::load_gltf(&path).unwrap();
    let _ = std::fs::remove_file(&path);
    let _ = std::fs::remove_file(path.with_extension("bin"));
    let mesh = ok.mesh.unwrap();
    assert_eq!((mesh.indices, mesh.weights[0]), (vec![0, 1, 2], [1.0, 0.0, 0.0, 0.0]));
    assert!(mesh.normals.is_none());
    assert_err_names_path(&tiny_skinned("range", 5, [1.0, 0.0, 0.0, 0.0]), "joint index 5");
    assert_err_names_path(&tiny_skinned("zero", 0, [0.0; 4]), "vertex 0");
    assert_err_names_path(&tiny_skinned("nan", 0, [f32::NAN, 1.0, 0.0, 0.0]), "vertex 0");
}

/// Canonical Gaussians on the figure's surface: the count asked for, every centre on a template
/// triangle (within 1e-5 of its plane and inside it), unit rotations whose z axis is that
/// triangle's normal, the influences of one of its corners, seeded (the same seed, the same
/// Gaussians).
#[test]
fn canonical_gaussians_lie_on_the_template() {
    let rig = figure();
    let mesh = rig.mesh.as_ref().unwrap();
    let c = vksplat::rig::gaussians_on_surface(mesh, 3000, 1, 7).unwrap();
    assert_eq!(c.scene.len(), 3000);
    c.scene.validate().unwrap();
    let again = vksplat::rig::gaussians_on_surface(mesh, 3000, 1, 7).unwrap();
    assert_eq!(again.scene.means, c.scene.means);
    let p = |i: u32| glam::Vec3::from_array(mesh.positions[i as usize]);
    for (i, m) in c.scene.means.iter().enumerate() {
        let m = glam::Vec3::from_array(*m);
        let q = c.scene.quats[i];
        let q = glam::Quat::from_xyzw(q[1], q[2], q[3], q[0]);
        assert!((q.length() - 1.0).abs() < 1e-5);
        let z = q * glam::Vec3::Z;
        // The triangle it lies on: within 1e-5 of its plane, inside it, normal along z.
        let on: Vec<&[u32]> = mesh
            .indices
            .chunks_exact(3)
            .filter(|t| {
                let (a, b, cc) = (p(t[0]), p(t[1]), p(t[2]));
                let n = (b - a).cross(cc - a);
                if n.length() == 0.0 {
                    return false;
                }
                let n = n.normalize();
                let inside = [(a, b), (b, cc), (cc, a)].iter().all(|(x, y)| (*y - *x).cross(m - *x).dot(n) >= -1e-5);
                (m - a).dot(n).abs() < 1e-5 && inside && z.dot(n) > 0.999
            })
            .collect();
        assert!(!on.is_empty(), "Gaussian {i} at {m} lies on no template triangle with its normal");
        let corner = |v: &u32| mesh.joints[*v as usize] == c.joints[i] && mesh.weights[*v as usize] == c.weights[i];
        assert!(on.iter().any(|t| t.iter().any(corner)), "Gaussian {i} has one of its triangle's corners' influences");
    }
    assert!(vksplat::rig::gaussians_on_surface(mesh, 10, 4, 7).is_err(), "SH degree 4");
}
