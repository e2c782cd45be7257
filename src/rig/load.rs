//! `Rig::load_gltf`: reads the first skin of a glTF 2.0 file with the `gltf` crate, checking every
//! accessor before reading it, so that a malformed file is an error, never a panic.

use std::collections::HashMap;
use std::path::Path;

use glam::{Mat4, Quat, Vec3};
use gltf::accessor::{DataType, Dimensions};
use gltf::animation::util::ReadOutputs;
use gltf::{Accessor, Document};

use super::{Animation, Channel, Interpolation, Joint, Property, Rig, SkinnedMesh, Trs};
use crate::{Error, Result};

type Buffers = Vec<gltf::buffer::Data>;

impl Rig {
    /// Loads the first skin of a glTF 2.0 file (`.gltf` with embedded or external buffers, or
    /// `.glb`): its joints, inverse bind matrices, the mesh of the first node that uses it and
    /// every animation's channels on its joints. A missing file is `Error::Io`; a file that is
    /// not glTF, has no skin, lacks buffers or holds inconsistent data is `Error::Format`.
    pub fn load_gltf(path: impl AsRef<Path>) -> Result<Rig> {
        let path = path.as_ref();
        let fail = |reason: String| Error::Format { path: path.to_path_buf(), reason };
        let bytes = std::fs::read(path).map_err(|source| Error::Io { path: path.to_path_buf(), source })?;
        let gltf = gltf::Gltf::from_slice(&bytes).map_err(|e| fail(format!("not a valid glTF 2.0 file: {e}")))?;
        let base = path.parent().unwrap_or(Path::new("."));
        let mut blob = gltf.blob.clone();
        let mut buffers = Vec::new();
        for buffer in gltf.document.buffers() {
            let source = match buffer.source() {
                gltf::buffer::Source::Uri(uri) if uri.starts_with("data:") => "data URI".to_string(),
                gltf::buffer::Source::Uri(uri) => format!("{uri:?}"),
                gltf::buffer::Source::Bin => "GLB BIN chunk".to_string(),
            };
            let bad = |why: String| fail(format!("buffer {} ({source}): {why}", buffer.index()));
            if let gltf::buffer::Source::Uri(uri) = buffer.source() {
                // The gltf crate panics on a relative URI whose %-escapes are not UTF-8.
                if !uri.contains(':') && !percent_decodes_to_utf8(uri) {
                    return Err(bad("bad %-escapes".into()));
                }
            }
            let data = gltf::buffer::Data::from_source_and_blob(buffer.source(), Some(base), &mut blob)
                .map_err(|e| bad(e.to_string()))?;
            if data.len() < buffer.length() {
                return Err(bad(format!("{} bytes where byteLength is {}", data.len(), buffer.length())));
            }
            buffers.push(data);
        }
        load(&gltf.document, &buffers).map_err(fail)
    }
}

fn load(doc: &Document, buffers: &Buffers) -> Result<Rig, String> {
    let skin = doc.skins().next().ok_or("no skin")?;
    let nodes: Vec<gltf::Node> = doc.nodes().collect();
    let local: Vec<Mat4> = nodes.iter().map(|n| Mat4::from_cols_array_2d(&n.transform().matrix())).collect();
    if let Some(i) = local.iter().position(|m| !m.is_finite()) {
        return Err(format!("node {i}: transform is not finite"));
    }
    let parent = node_parents(&nodes)?;
    let joint_nodes: Vec<usize> = skin.joints().map(|n| n.index()).collect();
    if joint_nodes.is_empty() {
        return Err("skin 0 has no joints".into());
    }
    let joint_of: HashMap<usize, usize> = joint_nodes.iter().enumerate().map(|(j, &n)| (n, j)).collect();
    if joint_of.len() != joint_nodes.len() {
        return Err("skin 0 lists a node twice".into());
    }

    let mut joints = Vec::with_capacity(joint_nodes.len());
    for &n in &joint_nodes {
        let node = &nodes[n];
        let (t, r, s) = node.transform().decomposed();
        let rotation = unit_quat(Quat::from_array(r)).ok_or(format!("node {n}: rotation is not a quaternion"))?;
        let rest = Trs { translation: Vec3::from_array(t), rotation, scale: Vec3::from_array(s) };
        let mut parent_offset = Mat4::IDENTITY;
        let mut joint_parent = None;
        let mut a = parent[n];
        while let Some(p) = a {
            if let Some(&j) = joint_of.get(&p) {
                joint_parent = Some(j);
                break;
            }
            parent_offset = local[p] * parent_offset;
            a = parent[p];
        }
        let name = node.name().map_or_else(|| format!("node {n}"), str::to_string);
        joints.push(Joint { name, parent: joint_parent, rest, parent_offset });
    }

    let get = |b: gltf::Buffer| buffers.get(b.index()).map(|d| &d.0[..]);
    let inverse_bind = match skin.inverse_bind_matrices() {
        None => vec![Mat4::IDENTITY; joints.len()],
        Some(acc) => {
            check(&acc, "inverseBindMatrices", &[DataType::F32], Dimensions::Mat4)?;
            let m: Vec<Mat4> = skin
                .reader(get)
                .read_inverse_bind_matrices()
                .ok_or("inverseBindMatrices: no data")?
                .map(|c| Mat4::from_cols_array_2d(&c))
                .collect();
            if m.len() != joints.len() || m.iter().any(|m| !m.is_finite()) {
                return Err(format!("{} finite inverse bind matrices expected for {} joints", m.len(), joints.len()));
            }
            m
        }
    };

    let mesh_node = nodes.iter().find(|n| n.skin().is_some_and(|s| s.index() == skin.index()) && n.mesh().is_some());
    let (mesh, mesh_node_world) = match mesh_node.and_then(|n| n.mesh().map(|m| (n.index(), m))) {
        Some((n, m)) => (Some(load_mesh(&m, buffers, joints.len())?), world_of(n, &parent, &local)),
        None => (None, Mat4::IDENTITY),
    };

    let animations = doc.animations().map(|a| load_animation(&a, buffers, &joint_of)).collect::<Result<_, _>>()?;
    Ok(Rig { joints, inverse_bind, mesh, mesh_node_world, animations })
}

/// Each node's parent, checking that the nodes form a forest (one parent each, no cycle).
fn node_parents(nodes: &[gltf::Node]) -> Result<Vec<Option<usize>>, String> {
    let mut parent = vec![None; nodes.len()];
    for node in nodes {
        for c in node.children() {
            if parent[c.index()].replace(node.index()).is_some() || c.index() == node.index() {
                return Err(format!("node {} has more than one parent", c.index()));
            }
        }
    }
    for start in 0..nodes.len() {
        let (mut a, mut steps) = (parent[start], 0);
        while let Some(p) = a {
            steps += 1;
            if steps > nodes.len() {
                return Err(format!("node {start}: the node hierarchy has a cycle"));
            }
            a = parent[p];
        }
    }
    Ok(parent)
}

fn world_of(mut n: usize, parent: &[Option<usize>], local: &[Mat4]) -> Mat4 {
    let mut world = local[n];
    while let Some(p) = parent[n] {
        world = local[p] * world;
        n = p;
    }
    world
}

fn unit_quat(q: Quat) -> Option<Quat> {
    (q.is_finite() && q.length() > 1e-6).then(|| q.normalize())
}

/// Checks what the gltf crate's readers assume (and would panic on): component type, shape,
/// a non-empty count, a stride that holds an element, and data within its buffer view.
fn check(acc: &Accessor, what: &str, types: &[DataType], dims: Dimensions) -> Result<(), String> {
    let bad = |why: String| Err(format!("{what} (accessor {}): {why}", acc.index()));
    if !types.contains(&acc.data_type()) || acc.dimensions() != dims {
        return bad(format!("{:?} {:?} where {dims:?} of {types:?} is expected", acc.data_type(), acc.dimensions()));
    }
    if acc.sparse().is_some() {
        return bad("sparse accessors are not supported".into());
    }
    let Some(view) = acc.view() else { return bad("no buffer view".into()) };
    let size = acc.size();
    let stride = view.stride().unwrap_or(size);
    let end = acc.count().checked_sub(1).and_then(|c| c.checked_mul(stride)).and_then(|x| x.checked_add(size));
    let end = end.and_then(|e| e.checked_add(acc.offset()));
    let view_end = view.offset().checked_add(view.length());
    if acc.count() == 0
        || stride < size
        || end.is_none_or(|e| e > view.length())
        || view_end.is_none_or(|e| e > view.buffer().length())
    {
        return bad(format!("{} elements of {size} bytes (stride {stride}) do not fit its buffer view", acc.count()));
    }
    Ok(())
}

fn load_mesh(mesh: &gltf::Mesh, buffers: &Buffers, joint_count: usize) -> Result<SkinnedMesh, String> {
    use gltf::Semantic;
    let get = |b: gltf::Buffer| buffers.get(b.index()).map(|d| &d.0[..]);
    let mut out =
        SkinnedMesh { positions: vec![], normals: Some(vec![]), joints: vec![], weights: vec![], indices: vec![] };
    for prim in mesh.primitives().filter(|p| p.mode() == gltf::mesh::Mode::Triangles) {
        let at = |what: &str| format!("mesh {} primitive {}: {what}", mesh.index(), prim.index());
        let accessor = |s: Semantic| prim.get(&s).ok_or_else(|| at(&format!("no {s:?}")));
        check(&accessor(Semantic::Positions)?, &at("POSITION"), &[DataType::F32], Dimensions::Vec3)?;
        check(&accessor(Semantic::Joints(0))?, &at("JOINTS_0"), &[DataType::U8, DataType::U16], Dimensions::Vec4)?;
        let weight_types = [DataType::U8, DataType::U16, DataType::F32];
        check(&accessor(Semantic::Weights(0))?, &at("WEIGHTS_0"), &weight_types, Dimensions::Vec4)?;
        if prim.get(&Semantic::Joints(1)).is_some() || prim.get(&Semantic::Weights(1)).is_some() {
            return Err(at("more than 4 joint influences (JOINTS_1/WEIGHTS_1) are not supported"));
        }
        let reader = prim.reader(get);
        let no_data = |what| at(&format!("{what}: no data"));
        let positions: Vec<[f32; 3]> = reader.read_positions().ok_or_else(|| no_data("POSITION"))?.collect();
        let joints: Vec<[u16; 4]> = reader.read_joints(0).ok_or_else(|| no_data("JOINTS_0"))?.into_u16().collect();
        let weights: Vec<[f32; 4]> = reader.read_weights(0).ok_or_else(|| no_data("WEIGHTS_0"))?.into_f32().collect();
        let n = positions.len();
        if joints.len() != n || weights.len() != n {
            return Err(at(&format!("{n} positions, {} JOINTS_0, {} WEIGHTS_0", joints.len(), weights.len())));
        }
        let normals = match prim.get(&Semantic::Normals) {
            Some(acc) => {
                check(&acc, &at("NORMAL"), &[DataType::F32], Dimensions::Vec3)?;
                let v: Vec<[f32; 3]> = reader.read_normals().ok_or_else(|| no_data("NORMAL"))?.collect();
                if v.len() != n {
                    return Err(at(&format!("{} normals for {n} vertices", v.len())));
                }
                v
            }
            None => {
                out.normals = None;
                vec![]
            }
        };
        let indices: Vec<u32> = match prim.indices() {
            Some(acc) => {
                check(&acc, &at("indices"), &[DataType::U8, DataType::U16, DataType::U32], Dimensions::Scalar)?;
                reader.read_indices().ok_or_else(|| no_data("indices"))?.into_u32().collect()
            }
            None => (0..n as u32).collect(),
        };
        if !indices.len().is_multiple_of(3) {
            return Err(at(&format!("{} indices is not a whole number of triangles", indices.len())));
        }
        if let Some(i) = indices.iter().find(|&&i| i as usize >= n) {
            return Err(at(&format!("index {i} >= vertex count {n}")));
        }

        let base = out.positions.len();
        for (v, (j, w)) in joints.iter().zip(&weights).enumerate() {
            let vertex = || at(&format!("vertex {v} (merged vertex {})", base + v));
            if let Some(&bad) = j.iter().find(|&&j| j as usize >= joint_count) {
                return Err(format!("{}: joint index {bad} >= joint count {joint_count}", vertex()));
            }
            let sum: f32 = w.iter().sum();
            if w.iter().any(|x| !x.is_finite() || *x < 0.0) || !(sum.is_finite() && sum > 0.0) {
                return Err(format!("{}: joint weights {w:?} (sum {sum}) cannot be normalised", vertex()));
            }
            out.joints.push(j.map(u32::from));
            out.weights.push(w.map(|x| x / sum));
        }
        if let Some(v) = positions.iter().position(|p| !Vec3::from_array(*p).is_finite()) {
            return Err(at(&format!("vertex {v}: position is not finite")));
        }
        out.indices.extend(indices.iter().map(|&i| i + base as u32));
        out.positions.extend(positions);
        if let Some(all) = &mut out.normals {
            all.extend(normals);
        }
    }
    if out.positions.is_empty() {
        return Err(format!("mesh {}: no triangle primitive", mesh.index()));
    }
    Ok(out)
}

fn load_animation(
    anim: &gltf::Animation,
    buffers: &Buffers,
    joint_of: &HashMap<usize, usize>,
) -> Result<Animation, String> {
    use gltf::animation::{Interpolation as I, Property as P};
    let get = |b: gltf::Buffer| buffers.get(b.index()).map(|d| &d.0[..]);
    let mut channels = Vec::new();
    for ch in anim.channels() {
        let at = |what: &str| format!("animation {} channel {}: {what}", anim.index(), ch.index());
        let Some(&joint) = joint_of.get(&ch.target().node().index()) else { continue };
        let (property, dims, types) = match ch.target().property() {
            P::Translation => (Property::Translation, Dimensions::Vec3, &[DataType::F32][..]),
            P::Scale => (Property::Scale, Dimensions::Vec3, &[DataType::F32][..]),
            P::Rotation => {
                let types = &[DataType::F32, DataType::I8, DataType::U8, DataType::I16, DataType::U16][..];
                (Property::Rotation, Dimensions::Vec4, types)
            }
            P::MorphTargetWeights => continue,
        };
        let sampler = ch.sampler();
        let interpolation = match sampler.interpolation() {
            I::Step => Interpolation::Step,
            I::Linear => Interpolation::Linear,
            I::CubicSpline => Interpolation::CubicSpline,
        };
        check(&sampler.input(), &at("input"), &[DataType::F32], Dimensions::Scalar)?;
        check(&sampler.output(), &at("output"), types, dims)?;
        let reader = ch.reader(get);
        let times: Vec<f32> = reader.read_inputs().ok_or_else(|| at("input: no data"))?.collect();
        if times.iter().any(|t| !t.is_finite()) || times.windows(2).any(|w| w[0] >= w[1]) {
            return Err(at("key times are not finite and strictly increasing"));
        }
        let values: Vec<[f32; 4]> = match reader.read_outputs().ok_or_else(|| at("output: no data"))? {
            ReadOutputs::Translations(it) | ReadOutputs::Scales(it) => it.map(|[x, y, z]| [x, y, z, 0.0]).collect(),
            ReadOutputs::Rotations(it) => it.into_f32().collect(),
            ReadOutputs::MorphTargetWeights(_) => continue,
        };
        let cubic = interpolation == Interpolation::CubicSpline;
        let expected = times.len() * if cubic { 3 } else { 1 };
        if values.len() != expected || values.iter().flatten().any(|x| !x.is_finite()) {
            return Err(at(&format!("{} finite values for {} keys", values.len(), times.len())));
        }
        let is_key = |i: usize| !cubic || i % 3 == 1;
        let zero_quat = |(i, v): (usize, &[f32; 4])| is_key(i) && unit_quat(Quat::from_array(*v)).is_none();
        if property == Property::Rotation && values.iter().enumerate().any(zero_quat) {
            return Err(at("a rotation key is not a quaternion"));
        }
        channels.push(Channel { joint, property, interpolation, times, values });
    }
    let duration = channels.iter().filter_map(|c| c.times.last().copied()).fold(0.0, f32::max);
    let name = anim.name().map_or_else(|| format!("animation {}", anim.index()), str::to_string);
    Ok(Animation { name, channels, duration })
}

/// Whether `%XX` escapes in `uri` decode to UTF-8 (what the gltf crate unwraps).
fn percent_decodes_to_utf8(uri: &str) -> bool {
    let b = uri.as_bytes();
    let hex = |c: u8| (c as char).to_digit(16);
    let (mut out, mut i) = (Vec::with_capacity(b.len()), 0);
    while i < b.len() {
        match (b[i], b.get(i + 1).and_then(|&c| hex(c)), b.get(i + 2).and_then(|&c| hex(c))) {
            (b'%', Some(h), Some(l)) => {
                out.push((h * 16 + l) as u8);
                i += 3;
            }
            (c, _, _) => {
                out.push(c);
                i += 1;
            }
        }
    }
    std::str::from_utf8(&out).is_ok()
}
