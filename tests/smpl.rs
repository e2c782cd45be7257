//! SMPL-family body models (`Rig::load_smpl_npz`) on a small synthetic model in the SMPL `.npz`
//! layout (the real models may not be redistributed; no device needed):
//! - the shaped template and regressed joints, top-4 influences, the rest transforms; posed by
//!   axis-angle rotations and a root translation, the skinned vertices equal an independent f64
//!   SMPL skinning (`world_j = world_parent · T(J_j − J_parent) · R_j`, `M_j = world_j · T(−J_j)`);
//! - members the reader does not need (a string array, a wrong-typed `posedirs`) are skipped;
//! - errors name the member: missing, misshapen, too many betas, a parent after its child;
//! - SMPL-X-named pose files for such a rig: parameters, nested lists, and their errors.

use std::path::{Path, PathBuf};

use glam::{DMat4, DQuat, DVec3};
use vksplat::io::{npy_f32_bytes, zip_stored};
use vksplat::rig::{skin_positions_f64, Rig};

const JOINTS: usize = 5;
/// Parents: a root, a chain of two, and two branches (4294967295 = the root's "no parent").
const PARENTS: [f32; JOINTS] = [4_294_967_295.0, 0.0, 1.0, 1.0, 0.0];
const JOINT_AT: [[f32; 3]; JOINTS] =
    [[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 2.0, 0.0], [1.0, 1.2, 0.0], [-0.5, -0.2, 0.1]];

struct Model {
    v_template: Vec<f32>,
    shapedirs: Vec<f32>,
    regressor: Vec<f32>,
    weights: Vec<f32>,
    faces: Vec<f32>,
    v: usize,
}

/// 8 surface vertices and one locator vertex at each joint (the regressor picks it, so the joints
/// move with the shape as SMPL's do); weights with at most 4 nonzero per vertex, except vertex 0
/// with 5 (the smallest is dropped).
fn model(seed: u64) -> Model {
    let mut x = seed | 1;
    let mut u = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 40) as f32 / (1u64 << 24) as f32
    };
    let surface = 8;
    let v = surface + JOINTS;
    let mut v_template = Vec::new();
    for _ in 0..surface {
        v_template.extend([u() * 2.0 - 1.0, u() * 2.5 - 0.3, u() - 0.5]);
    }
    for p in JOINT_AT {
        v_template.extend(p);
    }
    let shapedirs: Vec<f32> = (0..v * 3 * 2).map(|_| 0.1 * (u() - 0.5)).collect();
    let mut regressor = vec![0.0; JOINTS * v];
    for j in 0..JOINTS {
        regressor[j * v + surface + j] = 1.0;
    }
    let mut weights = vec![0.0f32; v * JOINTS];
    for vi in 0..v {
        let row = &mut weights[vi * JOINTS..(vi + 1) * JOINTS];
        if vi >= surface {
            row[vi - surface] = 1.0;
            continue;
        }
        let skip = if vi == 0 { JOINTS } else { (u() * JOINTS as f32) as usize % JOINTS };
        for (j, w) in row.iter_mut().enumerate() {
            if j != skip {
                *w = 0.1 + u();
            }
        }
        if vi == 0 {
            row[4] = 0.01; // the smallest of five
        }
        let sum: f32 = row.iter().sum();
        row.iter_mut().for_each(|w| *w /= sum);
    }
    let faces = vec![0.0, 1.0, 2.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0];
    Model { v_template, shapedirs, regressor, weights, faces, v }
}

/// A hand-made `.npy` of a fixed-width unicode string (numpy's `<U3`), which the reader lacks.
fn unicode_npy() -> Vec<u8> {
    let header = "{'descr': '<U3', 'fortran_order': False, 'shape': (), }";
    let mut h = header.to_string();
    while !(10 + h.len() + 1).is_multiple_of(64) {
        h.push(' ');
    }
    h.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend((h.len() as u16).to_le_bytes());
    out.extend(h.as_bytes());
    for c in "lbs".chars() {
        out.extend((c as u32).to_le_bytes());
    }
    out
}

fn write_model(m: &Model, path: &Path, leave_out: &str, edit: impl Fn(&str, Vec<usize>) -> Vec<usize>) {
    let v = m.v;
    let arrays: Vec<(&str, Vec<usize>, &[f32])> = vec![
        ("v_template", vec![v, 3], &m.v_template),
        ("shapedirs", vec![v, 3, 2], &m.shapedirs),
        ("J_regressor", vec![JOINTS, v], &m.regressor),
        ("weights", vec![v, JOINTS], &m.weights),
        ("kintree_table", vec![2, JOINTS], &[]),
        ("f", vec![3, 3], &m.faces),
    ];
    let kintree: Vec<f32> = PARENTS.iter().copied().chain((0..JOINTS).map(|j| j as f32)).collect();
    let mut files = vec![("bs_style.npy".to_string(), unicode_npy()), ("posedirs.npy".to_string(), unicode_npy())];
    for (name, shape, data) in arrays {
        if name == leave_out {
            continue;
        }
        let data = if name == "kintree_table" { &kintree[..] } else { data };
        let shape = edit(name, shape);
        let count: usize = shape.iter().product();
        let mut data = data.to_vec();
        data.resize(count, 0.0);
        files.push((format!("{name}.npy"), npy_f32_bytes(&shape, &data).unwrap()));
    }
    std::fs::write(path, zip_stored(&files).unwrap()).unwrap();
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("vksplat-smpl-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn an_smpl_layout_model_loads_shapes_and_poses_like_smpl() {
    let m = model(0x5eed_0001);
    let path = scratch("model.npz");
    write_model(&m, &path, "", |_, s| s);
    let betas = [0.7f32, -1.3];
    let rig = Rig::load_smpl_npz(&path, &betas).unwrap();
    let mesh = rig.mesh.as_ref().unwrap();
    assert_eq!((rig.joints.len(), mesh.positions.len(), mesh.indices.len()), (JOINTS, m.v, 9));
    // The shaped template and the joints regressed from it.
    let shaped: Vec<[f64; 3]> = (0..m.v)
        .map(|vi| {
            std::array::from_fn(|c| {
                let e = 3 * vi + c;
                f64::from(m.v_template[e]) + (0..2).map(|k| f64::from(m.shapedirs[e * 2 + k] * betas[k])).sum::<f64>()
            })
        })
        .collect();
    for (vi, p) in mesh.positions.iter().enumerate() {
        for c in 0..3 {
            assert!((f64::from(p[c]) - shaped[vi][c]).abs() < 1e-5, "vertex {vi}: {p:?} vs {:?}", shaped[vi]);
        }
    }
    let joint_at = |j: usize| DVec3::from_array(shaped[8 + j]);
    for (j, joint) in rig.joints.iter().enumerate() {
        let parent = [None, Some(0), Some(1), Some(1), Some(0)][j];
        assert_eq!(joint.parent, parent, "joint {j}");
        let want = joint_at(j) - parent.map(joint_at).unwrap_or(DVec3::ZERO);
        assert!((joint.rest.translation.as_dvec3() - want).length() < 1e-5, "joint {j} rest {:?}", joint.rest);
    }
    // Vertex 0 keeps its four largest weights, renormalised.
    let w0 = &m.weights[..JOINTS];
    assert!(
        !mesh.joints[0].contains(&4) || mesh.weights[0][mesh.joints[0].iter().position(|&j| j == 4).unwrap()] == 0.0
    );
    let kept: f32 = w0[..4].iter().sum();
    for (slot, &j) in mesh.joints[0].iter().enumerate() {
        assert!((mesh.weights[0][slot] - w0[j as usize] / kept).abs() < 1e-6);
    }

    // Posed: an independent SMPL skinning in f64.
    let rotations: Vec<[f32; 3]> =
        vec![[0.1, 0.2, -0.3], [0.5, -0.1, 0.2], [-0.4, 0.3, 0.1], [0.0, 0.0, 0.9], [0.2, -0.6, 0.0]];
    let transl = [0.3f32, -0.2, 1.5];
    let local = rig.local_pose_axis_angle(&rotations, transl).unwrap();
    let skin = rig.skin_matrices_world(&rig.world_matrices(&local));
    let got = skin_positions_f64(mesh, &skin);
    let rot = |aa: [f32; 3]| {
        let v = DVec3::from_array(aa.map(f64::from));
        DMat4::from_quat(DQuat::from_axis_angle(v.normalize(), v.length()))
    };
    let mut world = vec![DMat4::IDENTITY; JOINTS];
    for j in 0..JOINTS {
        let parent = [None, Some(0), Some(1), Some(1), Some(0)][j];
        let offset = joint_at(j) - parent.map(joint_at).unwrap_or(DVec3::ZERO);
        let base =
            parent.map(|p| world[p]).unwrap_or(DMat4::from_translation(DVec3::from_array(transl.map(f64::from))));
        world[j] = base * DMat4::from_translation(offset) * rot(rotations[j]);
    }
    for (vi, g) in got.iter().enumerate() {
        let p = DVec3::from_array(shaped[vi]);
        let mut want = DVec3::ZERO;
        for (&j, &w) in mesh.joints[vi].iter().zip(&mesh.weights[vi]) {
            let m = world[j as usize] * DMat4::from_translation(-joint_at(j as usize));
            want += f64::from(w) * m.transform_point3(p);
        }
        assert!((DVec3::from_array(*g) - want).length() < 1e-4, "vertex {vi}: {g:?} vs {want}");
    }
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn smpl_model_errors_name_the_member() {
    let m = model(0x5eed_0002);
    let path = scratch("bad.npz");
    let expect = |leave_out: &str, edit: &dyn Fn(&str, Vec<usize>) -> Vec<usize>, betas: &[f32], needle: &str| {
        write_model(&m, &path, leave_out, edit);
        let err = Rig::load_smpl_npz(&path, betas).expect_err(needle).to_string();
        assert!(err.contains(needle) && err.contains("bad.npz"), "{err:?} lacks {needle:?}");
    };
    let same = |_: &str, s: Vec<usize>| s;
    expect("weights", &same, &[], "\"weights\"");
    expect("", &|n, s| if n == "J_regressor" { vec![JOINTS, m.v - 1] } else { s }, &[], "J_regressor");
    expect("", &same, &[0.1, 0.2, 0.3], "3 betas");
    assert!(Rig::load_smpl_npz(scratch("missing.npz"), &[]).is_err());
    std::fs::write(&path, b"not a zip").unwrap();
    assert!(Rig::load_smpl_npz(&path, &[]).is_err());
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn smpl_pose_files_read_their_parameters() {
    use vksplat::avatar::dataset::{read_pose, PoseSpec};
    let m = model(0x5eed_0003);
    let path = scratch("posed.npz");
    write_model(&m, &path, "", |_, s| s);
    let rig = Rig::load_smpl_npz(&path, &[]).unwrap();
    let pose = scratch("0001.json");
    let read = |text: &str| {
        std::fs::write(&pose, text).unwrap();
        read_pose(&pose, "0001", &rig)
    };
    let (spec, offsets) =
        read(r#"{"global_orient": [0.1, 0, 0], "body_pose": [[0, 0.2, 0], [0, 0, 0.3], [0, 0, 0], [0.4, 0, 0]], "transl": [1, 2, 3]}"#)
            .unwrap();
    assert!(offsets.is_empty());
    let PoseSpec::AxisAngle { rotations, translation } = spec else { panic!("{spec:?}") };
    assert_eq!(rotations, vec![[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, 0.3], [0.0; 3], [0.4, 0.0, 0.0]]);
    assert_eq!(translation, [1.0, 2.0, 3.0]);
    let (spec, _) = read(r#"{"transl": [0, 0, 1]}"#).unwrap();
    assert!(matches!(spec, PoseSpec::AxisAngle { ref rotations, .. } if rotations.iter().all(|r| *r == [0.0; 3])));
    for (text, needle) in [
        (r#"{"body_pose": [0, 0, 0]}"#, "\"body_pose\" has 3 numbers, 12 expected"),
        (r#"{"global_orient": [0, "a", 0]}"#, "\"global_orient\" holds"),
        (r#"{"global_orient": [0, 0, 0], "time": 0.5}"#, "both"),
        (r#"{"transl": [0, 0]}"#, "\"transl\" has 2"),
    ] {
        let err = read(text).expect_err(needle).to_string();
        assert!(err.contains(needle) && err.contains("0001"), "{err:?} lacks {needle:?}");
    }
    std::fs::remove_file(&path).unwrap();
    std::fs::remove_file(&pose).unwrap();
}
