//! Mesh export: marching cubes on analytic signed distance fields (vertices on the surface,
//! closed spheres and boxes watertight with Euler characteristic 2, a torus 0, random fields
//! manifold with borders only on the grid's faces), the mesh PLY round trip, and (below) the GPU
//! TSDF integration against the f64 reference and fusion end to end.

mod common;

use common::Rng;
use vksplat::io::{load_mesh_ply, save_mesh_ply};
use vksplat::mesh::{marching_cubes, SampledField, TriangleMesh};

fn uniform(rng: &mut Rng) -> f64 {
    (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64
}

/// Samples `f` on an `n`³ grid with `spacing`, origin `origin`.
fn sample(n: [usize; 3], origin: [f64; 3], spacing: f64, f: impl Fn([f64; 3]) -> f64) -> Vec<f32> {
    let mut v = Vec::with_capacity(n[0] * n[1] * n[2]);
    for k in 0..n[2] {
        for j in 0..n[1] {
            for i in 0..n[0] {
                let p =
                    [origin[0] + spacing * i as f64, origin[1] + spacing * j as f64, origin[2] + spacing * k as f64];
                v.push(f(p) as f32);
            }
        }
    }
    v
}

fn field<'a>(n: [usize; 3], origin: [f64; 3], spacing: f64, values: &'a [f32]) -> SampledField<'a> {
    SampledField { dims: n, origin, spacing, values, colors: None }
}

fn max_abs(mesh: &TriangleMesh, f: impl Fn([f64; 3]) -> f64) -> f64 {
    mesh.positions.iter().map(|p| f(p.map(f64::from)).abs()).fold(0.0, f64::max)
}

fn sphere_sdf(c: [f64; 3], r: f64) -> impl Fn([f64; 3]) -> f64 {
    move |p| ((p[0] - c[0]).powi(2) + (p[1] - c[1]).powi(2) + (p[2] - c[2]).powi(2)).sqrt() - r
}

#[test]
fn sphere_is_watertight_genus_zero_and_on_the_surface() {
    let mut rng = Rng::for_test("sphere_is_watertight_genus_zero_and_on_the_surface");
    for _ in 0..4 {
        let h = 0.04 + 0.04 * uniform(&mut rng);
        let r = 0.4 + 0.4 * uniform(&mut rng);
        let n = ((2.0 * r + 0.4) / h).ceil() as usize + 2;
        let c = [0.2 + r + h * uniform(&mut rng), 0.2 + r + h * uniform(&mut rng), 0.2 + r + h * uniform(&mut rng)];
        let f = sphere_sdf(c, r);
        let values = sample([n, n + 1, n + 2], [0.0; 3], h, &f);
        let mesh = marching_cubes(&field([n, n + 1, n + 2], [0.0; 3], h, &values)).unwrap();
        assert!(mesh.triangles.len() > 100, "{} triangles", mesh.triangles.len());
        let err = max_abs(&mesh, &f);
        assert!(err <= h / 2.0, "max |sdf| of a vertex {err} > h/2 = {}", h / 2.0);
        let edges = mesh.edge_report();
        assert!(edges.is_closed_oriented_manifold(), "{edges:?}");
        assert_eq!(mesh.euler_characteristic(), 2);
        let (_, components) = mesh.triangle_components();
        assert_eq!(components, 1);
        let vol = mesh.signed_volume();
        let want = 4.0 / 3.0 * std::f64::consts::PI * r.powi(3);
        assert!((vol - want).abs() < 0.05 * want, "volume {vol} vs {want} (positive: faces point outwards)");
        // Indexed: no two vertices at the same place (each crossing made once).
        let mut sorted: Vec<[u32; 3]> = mesh.positions.iter().map(|p| p.map(f32::to_bits)).collect();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), mesh.positions.len());
    }
}

#[test]
fn plane_vertices_lie_on_it_and_face_its_normal() {
    let mut rng = Rng::for_test("plane_vertices_lie_on_it_and_face_its_normal");
    for _ in 0..4 {
        let mut nrm = [uniform(&mut rng) - 0.5, uniform(&mut rng) - 0.5, uniform(&mut rng) - 0.5];
        let len = (nrm[0] * nrm[0] + nrm[1] * nrm[1] + nrm[2] * nrm[2]).sqrt().max(1e-3);
        nrm = nrm.map(|v| v / len);
        let h = 0.1;
        let d = 0.6 + 0.2 * uniform(&mut rng);
        let f = move |p: [f64; 3]| p[0] * nrm[0] + p[1] * nrm[1] + p[2] * nrm[2] - d;
        let dims = [13, 12, 11];
        let values = sample(dims, [0.0; 3], h, f);
        let mesh = marching_cubes(&field(dims, [0.0; 3], h, &values)).unwrap();
        if mesh.is_empty() {
            continue; // the plane missed this box
        }
        assert!(max_abs(&mesh, f) < 1e-5, "linear field: interpolation is exact");
        let e = mesh.edge_report();
        assert_eq!((e.non_manifold, e.misoriented), (0, 0), "{e:?}");
        assert!(e.boundary > 0, "a plane cut by the box has a border");
        for t in &mesh.triangles {
            let p = t.map(|i| mesh.positions[i as usize].map(f64::from));
            let (u, v) = ([0, 1, 2].map(|a| p[1][a] - p[0][a]), [0, 1, 2].map(|a| p[2][a] - p[0][a]));
            let cr = [u[1] * v[2] - u[2] * v[1], u[2] * v[0] - u[0] * v[2], u[0] * v[1] - u[1] * v[0]];
            let dot = cr[0] * nrm[0] + cr[1] * nrm[1] + cr[2] * nrm[2];
            assert!(dot >= -1e-9, "triangle {t:?} faces away from the positive side");
        }
    }
}

#[test]
fn box_and_torus_topology() {
    let h = 0.05;
    let (c, half) = ([0.52, 0.49, 0.51], [0.3, 0.2, 0.25]);
    let boxf = move |p: [f64; 3]| {
        let q = [0, 1, 2].map(|a| (p[a] - c[a]).abs() - half[a]);
        let outside = q.map(|v| v.max(0.0));
        (outside[0] * outside[0] + outside[1] * outside[1] + outside[2] * outside[2]).sqrt()
            + q[0].max(q[1]).max(q[2]).min(0.0)
    };
    let dims = [22, 21, 23];
    let values = sample(dims, [0.0; 3], h, boxf);
    let mesh = marching_cubes(&field(dims, [0.0; 3], h, &values)).unwrap();
    assert!(max_abs(&mesh, boxf) <= h / 2.0, "box vertices within h/2: {}", max_abs(&mesh, boxf));
    assert!(mesh.edge_report().is_closed_oriented_manifold(), "{:?}", mesh.edge_report());
    assert_eq!(mesh.euler_characteristic(), 2);
    let want = 8.0 * half[0] * half[1] * half[2];
    assert!((mesh.signed_volume() - want).abs() < 0.1 * want, "box volume {} vs {want}", mesh.signed_volume());

    let torus = |p: [f64; 3]| {
        let (x, y, z) = (p[0] - 0.51, p[1] - 0.5, p[2] - 0.49);
        let q = ((x * x + y * y).sqrt() - 0.3, z);
        (q.0 * q.0 + q.1 * q.1).sqrt() - 0.12
    };
    let dims = [22, 22, 12];
    let values = sample(dims, [0.0, 0.0, 0.22], h, torus);
    let mesh = marching_cubes(&field(dims, [0.0, 0.0, 0.22], h, &values)).unwrap();
    assert!(mesh.edge_report().is_closed_oriented_manifold(), "{:?}", mesh.edge_report());
    assert_eq!(mesh.euler_characteristic(), 0, "a torus has genus 1");
    assert!(max_abs(&mesh, torus) <= h / 2.0);
}

/// Random signs exercise every case of the table: the mesh is an oriented manifold whose border
/// lies only on the grid's outer faces.
#[test]
fn random_fields_are_manifold_inside_the_grid() {
    let mut rng = Rng::for_test("random_fields_are_manifold_inside_the_grid");
    for dims in [[2, 2, 2], [9, 8, 7], [5, 1, 4], [1, 1, 1], [0, 3, 3], [16, 15, 17]] {
        let n = dims[0] * dims[1] * dims[2];
        let values: Vec<f32> =
            (0..n).map(|_| (uniform(&mut rng) - 0.5) as f32).map(|v| if v == 0.0 { 0.25 } else { v }).collect();
        let colors: Vec<[f32; 3]> = (0..n).map(|_| [0, 1, 2].map(|_| uniform(&mut rng) as f32)).collect();
        let f = SampledField { dims, origin: [1.0, 2.0, 3.0], spacing: 0.5, values: &values, colors: Some(&colors) };
        let mesh = marching_cubes(&f).unwrap();
        assert_eq!(mesh.colors.len(), mesh.positions.len());
        let e = mesh.edge_report();
        assert_eq!((e.non_manifold, e.misoriented), (0, 0), "{dims:?}: {e:?}");
        // Border edges: both ends on the same outer face of the grid.
        let on_face = |p: [f32; 3], a: usize, hi: bool| {
            let g = (f64::from(p[a]) - [1.0, 2.0, 3.0][a]) / 0.5;
            let target = if hi { dims[a] as f64 - 1.0 } else { 0.0 };
            (g - target).abs() < 1e-4
        };
        let mut uses = std::collections::HashMap::new();
        for t in &mesh.triangles {
            for k in 0..3 {
                let (a, b) = (t[k].min(t[(k + 1) % 3]), t[k].max(t[(k + 1) % 3]));
                *uses.entry((a, b)).or_insert(0) += 1;
            }
        }
        for ((a, b), _) in uses.iter().filter(|(_, &u)| u == 1) {
            let (pa, pb) = (mesh.positions[*a as usize], mesh.positions[*b as usize]);
            let shared = (0..3).any(|ax| [false, true].iter().any(|&hi| on_face(pa, ax, hi) && on_face(pb, ax, hi)));
            assert!(shared, "{dims:?}: border edge {pa:?}-{pb:?} inside the grid");
        }
        // Every vertex lies on a cell edge inside the grid.
        for p in &mesh.positions {
            for a in 0..3 {
                let g = (f64::from(p[a]) - [1.0, 2.0, 3.0][a]) / 0.5;
                assert!(g >= -1e-6 && g <= dims[a] as f64 - 1.0 + 1e-6);
            }
        }
    }
}

#[test]
fn unobserved_cells_leave_a_border_and_bad_fields_are_errors() {
    let h = 0.1;
    let f = sphere_sdf([0.75, 0.75, 0.75], 0.5);
    let dims = [16, 16, 16];
    let mut values = sample(dims, [0.0; 3], h, &f);
    // Unobserved half: NaN (the TSDF's weight-0 voxels).
    for (idx, v) in values.iter_mut().enumerate() {
        if idx % 16 < 7 {
            *v = f32::NAN;
        }
    }
    let mesh = marching_cubes(&field(dims, [0.0; 3], h, &values)).unwrap();
    let e = mesh.edge_report();
    assert!(!mesh.is_empty() && e.boundary > 0 && e.non_manifold == 0 && e.misoriented == 0, "{e:?}");
    assert!(mesh.positions.iter().all(|p| p[0] >= 0.6 - 1e-6), "no vertex from a cell with a NaN corner");
    let short = vec![0.0f32; 10];
    assert!(marching_cubes(&field(dims, [0.0; 3], h, &short)).is_err());
    assert!(marching_cubes(&field([2, 2, 2], [0.0; 3], 0.0, &short[..8])).is_err());
    let colors = vec![[0.0f32; 3]; 3];
    let bad =
        SampledField { dims: [2, 2, 2], origin: [0.0; 3], spacing: 1.0, values: &short[..8], colors: Some(&colors) };
    assert!(marching_cubes(&bad).is_err());
}

#[test]
fn small_components_are_removed() {
    // Two spheres, a big and a small one.
    let big = sphere_sdf([0.8, 0.8, 0.8], 0.5);
    let small = sphere_sdf([1.8, 1.8, 1.8], 0.15);
    let dims = [22, 22, 22];
    let values = sample(dims, [0.0; 3], 0.1, |p| big(p).min(small(p)));
    let mut mesh = marching_cubes(&field(dims, [0.0; 3], 0.1, &values)).unwrap();
    assert_eq!(mesh.triangle_components().1, 2);
    let before = mesh.triangles.len();
    let removed = mesh.remove_small_components(before / 4);
    assert!(removed > 0 && removed < before / 4);
    assert_eq!(mesh.triangle_components().1, 1);
    assert!(mesh.edge_report().is_closed_oriented_manifold());
    assert_eq!(mesh.euler_characteristic(), 2);
    assert!(mesh.positions.iter().all(|p| p[0] < 1.4), "the small sphere's vertices are gone too");
}

#[test]
fn mesh_ply_round_trip_and_errors() {
    let dir = std::env::temp_dir().join(format!("vksplat-mesh-ply-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut mesh = TriangleMesh {
        positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, -2.5], [1.0, 1.0, 1e-7]],
        colors: vec![[255, 0, 0], [0, 255, 0], [0, 0, 255], [1, 2, 3]],
        triangles: vec![[0, 1, 2], [2, 1, 3]],
    };
    let path = dir.join("m.ply");
    save_mesh_ply(&path, &mesh).unwrap();
    assert_eq!(load_mesh_ply(&path).unwrap(), mesh);
    let bytes = std::fs::read(&path).unwrap();
    let header_end = bytes.windows(11).position(|w| w == b"end_header\n").unwrap() + 11;
    let header = std::str::from_utf8(&bytes[..header_end]).unwrap();
    assert!(header.contains("format binary_little_endian 1.0"));
    assert!(header.contains("property uchar red") && header.contains("property list uchar int vertex_indices"));
    assert_eq!(bytes.len(), header_end + 4 * 15 + 2 * 13);
    // Without colours.
    mesh.colors.clear();
    save_mesh_ply(&path, &mesh).unwrap();
    assert_eq!(load_mesh_ply(&path).unwrap(), mesh);
    // Bad meshes are refused and leave the old file untouched, no temp file behind.
    let mut bad = mesh.clone();
    bad.triangles.push([0, 1, 4]);
    assert!(save_mesh_ply(&path, &bad).unwrap_err().to_string().contains("indexes past"));
    let mut bad = mesh.clone();
    bad.positions[1][2] = f32::NAN;
    assert!(save_mesh_ply(&path, &bad).is_err());
    let mut bad = mesh.clone();
    bad.colors = vec![[0; 3]];
    assert!(save_mesh_ply(&path, &bad).is_err());
    assert_eq!(load_mesh_ply(&path).unwrap(), mesh);
    let leftovers: Vec<_> =
        std::fs::read_dir(&dir).unwrap().filter_map(|e| e.ok()).filter(|e| e.file_name() != "m.ply").collect();
    assert!(leftovers.is_empty(), "{leftovers:?}");
    // Truncated file: a clear format error.
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() - 5]).unwrap();
    assert!(load_mesh_ply(&path).unwrap_err().to_string().contains("bytes"));
    let _ = std::fs::remove_dir_all(&dir);
}

// ---------------------------------------------------------------------------------------------
// GPU TSDF integration against the f64 reference, and fusion end to end.

use glam::Vec3;
use vksplat::camera::Camera;
use vksplat::mesh::{
    extract_mesh, fuse_frames, mesh_from_tsdf, DepthFrame, FrameList, MeshOptions, TsdfParams, TsdfVolume, VoxelGrid,
};
use vksplat::reference::integrate_tsdf;

/// A camera at `eye` looking at `target`, 60° horizontal field of view.
fn look(w: u32, h: u32, eye: Vec3, target: Vec3) -> Camera {
    let f = Camera::focal_from_fov(60f32.to_radians(), w);
    Camera::look_at(w, h, f, f * 1.1, eye, target, Vec3::NEG_Y)
}

/// A frame of random depths around `around` with every kind of bad pixel mixed in.
fn random_frame(rng: &mut Rng, cam: Camera, around: f32, spread: f32) -> DepthFrame {
    let n = (cam.width * cam.height) as usize;
    let mut depth = Vec::with_capacity(n);
    let mut alpha = Vec::with_capacity(n);
    let mut rgb = Vec::with_capacity(3 * n);
    for _ in 0..n {
        let d = match rng.below(40) {
            0 => f32::NAN,
            1 => f32::INFINITY,
            2 => -1.0,
            3 => 0.0,
            4 => 1e6,
            _ => around + spread * (uniform(rng) as f32 - 0.5),
        };
        depth.push(d);
        alpha.push(match rng.below(30) {
            0 => f32::NAN,
            _ => uniform(rng) as f32,
        });
        for _ in 0..3 {
            rgb.push(if rng.below(200) == 0 { f32::NAN } else { uniform(rng) as f32 });
        }
    }
    DepthFrame { camera: cam, depth, rgb, alpha }
}

#[test]
fn gpu_tsdf_integration_matches_f64_reference() {
    let ctx = common::ctx();
    let mut rng = Rng::for_test("gpu_tsdf_integration_matches_f64_reference");
    // f32 rounding moves u, v by ~1e-5 px at z = 1 (the reference widens the margin as 1/z).
    let margin = 2e-4;
    let mut compared_observed = 0usize;
    let (mut edges_total, mut voxels_total) = (0usize, 0usize);
    for case in 0..6 {
        let dims = [5 + 2 * rng.below(6), 3 + 2 * rng.below(5), 1 + 2 * rng.below(7)];
        let voxel = 0.05 + 0.1 * uniform(&mut rng);
        let origin = [uniform(&mut rng) - 0.5, uniform(&mut rng) - 0.5, uniform(&mut rng) - 0.5];
        let grid = VoxelGrid { origin, voxel_size: voxel, dims };
        let centre = Vec3::from(grid.centre(dims[0] / 2, dims[1] / 2, dims[2] / 2).map(|v| v as f32));
        let views = [0, 1, 3, 2, 4, 3][case];
        let mut frames = Vec::new();
        for v in 0..views {
            let (w, h) = (17 + rng.below(30), 9 + rng.below(30));
            let dir = Vec3::new(
                uniform(&mut rng) as f32 - 0.5,
                uniform(&mut rng) as f32 - 0.5,
                uniform(&mut rng) as f32 - 0.5,
            )
            .normalize_or(Vec3::Z);
            let dist = 1.5 + 2.0 * uniform(&mut rng) as f32;
            // One view from inside the volume: half the voxels are behind it.
            let eye = if v == 1 { centre + dir * 0.01 } else { centre + dir * dist };
            frames.push(random_frame(
                &mut rng,
                look(w, h, eye, centre + dir.any_orthonormal_vector() * 0.05),
                dist,
                1.5,
            ));
        }
        let params = TsdfParams { sdf_trunc: (3.0 * voxel) as f32, depth_trunc: 3.0, min_alpha: 0.3 };
        // Chunks of 1..3 slices (several dispatches) or the device's default.
        let slice = u64::from(dims[0] * dims[1]);
        let max_chunk = if case % 2 == 0 { slice * u64::from(1 + rng.below(3)) } else { u64::MAX };
        let mut volume = TsdfVolume::with_max_chunk_voxels(&ctx, grid, params, max_chunk).unwrap();
        volume.poison().unwrap();
        volume.reset().unwrap();
        for f in &frames {
            volume.integrate(f).unwrap();
        }
        assert_eq!(volume.frames_fused(), views as u32);
        let got = volume.download().unwrap();
        let want = integrate_tsdf(&grid, &params, &frames, margin);
        let n = grid.voxel_count() as usize;
        assert_eq!((got.tsdf.len(), got.weight.len(), got.color.len()), (n, n, n));
        assert!(
            got.tsdf.iter().chain(&got.weight).chain(got.color.iter().flatten()).all(|v| v.is_finite()),
            "NaN/Inf in the volume"
        );
        let mut edges = 0;
        for i in 0..n {
            if want.knife_edge[i] {
                edges += 1;
                continue;
            }
            assert_eq!(f64::from(got.weight[i]), want.weight[i], "case {case} voxel {i}: weight");
            assert!(
                (f64::from(got.tsdf[i]) - want.tsdf[i]).abs() <= 1e-5,
                "case {case} voxel {i}: tsdf {} vs {}",
                got.tsdf[i],
                want.tsdf[i]
            );
            for q in 0..3 {
                assert!((f64::from(got.color[i][q]) - want.color[i][q]).abs() <= 1e-5, "case {case} voxel {i}: colour");
            }
            compared_observed += usize::from(want.weight[i] > 0.0);
        }
        edges_total += edges;
        voxels_total += n;
        eprintln!("case {case}: {dims:?}, {views} views, {} chunks, {edges} knife-edge voxels", volume.chunk_count());
    }
    // Over all cases, not per case: the view from inside the volume sees the lattice at a
    // centimetre, where many voxel centres line up on pixel borders in one small grid (seeds
    // 1797610058715071049, 1797631162417755050: 4 of 75 and 11 of 175 with a 1e-3 px margin).
    assert!(edges_total * 20 <= voxels_total.max(100), "{edges_total} of {voxels_total} voxels on knife edges");
    assert!(
        compared_observed > 100,
        "only {compared_observed} observed voxels compared: the test fused almost nothing"
    );
    common::assert_validation_clean(&ctx);
}

#[test]
fn tsdf_volume_refuses_bad_input() {
    let ctx = common::ctx();
    let grid = VoxelGrid { origin: [0.0; 3], voxel_size: 0.1, dims: [4, 4, 4] };
    let params = TsdfParams { sdf_trunc: 0.3, depth_trunc: 5.0, min_alpha: 0.5 };
    let bad = |p: TsdfParams| TsdfVolume::new(&ctx, grid, p).is_err();
    assert!(bad(TsdfParams { sdf_trunc: 0.0, ..params }));
    assert!(bad(TsdfParams { depth_trunc: f32::NAN, ..params }));
    assert!(bad(TsdfParams { min_alpha: 2.0, ..params }));
    assert!(TsdfVolume::new(&ctx, VoxelGrid { dims: [0, 4, 4], ..grid }, params).is_err());
    let err = TsdfVolume::with_max_chunk_voxels(&ctx, grid, params, 15).err().unwrap().to_string();
    assert!(err.contains("slice"), "{err}");
    let mut volume = TsdfVolume::new(&ctx, grid, params).unwrap();
    let cam = look(8, 6, Vec3::new(0.0, 0.0, -2.0), Vec3::ZERO);
    let mut frame = DepthFrame { camera: cam, depth: vec![1.0; 48], rgb: vec![0.5; 144], alpha: vec![1.0; 48] };
    frame.depth.pop();
    assert!(volume.integrate(&frame).is_err());
    frame.depth.push(1.0);
    frame.camera.fx = f32::NAN;
    assert!(volume.integrate(&frame).is_err());
    frame.camera = look(0, 6, Vec3::new(0.0, 0.0, -2.0), Vec3::ZERO);
    assert!(volume.integrate(&frame).is_err());
    assert_eq!(volume.frames_fused(), 0);
    common::assert_validation_clean(&ctx);
}

/// Analytic depth of a sphere: depth along the camera z of the first hit, colour from the
/// normal, alpha 1 on the sphere and 0 elsewhere.
fn sphere_frame(cam: Camera, c: Vec3, r: f32) -> DepthFrame {
    let c2w = cam.world_to_camera.inverse();
    let eye = cam.position();
    let n = (cam.width * cam.height) as usize;
    let mut f = DepthFrame { camera: cam, depth: vec![0.0; n], rgb: vec![0.0; 3 * n], alpha: vec![0.0; n] };
    for y in 0..cam.height {
        for x in 0..cam.width {
            let dc = Vec3::new((x as f32 + 0.5 - cam.cx) / cam.fx, (y as f32 + 0.5 - cam.cy) / cam.fy, 1.0);
            let dw = c2w.transform_vector3(dc);
            // |eye + t·dw − c|² = r²
            let oc = eye - c;
            let (a, b, cc) = (dw.dot(dw), 2.0 * oc.dot(dw), oc.dot(oc) - r * r);
            let disc = b * b - 4.0 * a * cc;
            if disc < 0.0 {
                continue;
            }
            let t = (-b - disc.sqrt()) / (2.0 * a);
            let p = (y * cam.width + x) as usize;
            let normal = (eye + dw * t - c) / r;
            f.depth[p] = t; // dc.z = 1, so t is the camera-space z
            f.alpha[p] = 1.0;
            for q in 0..3 {
                f.rgb[3 * p + q] = 0.5 * (normal[q] + 1.0);
            }
        }
    }
    f
}

fn sphere_cameras(c: Vec3, dist: f32, w: u32, h: u32) -> Vec<Camera> {
    let mut cams = Vec::new();
    for (k, el) in [-50f32, -15.0, 20.0, 55.0].iter().enumerate() {
        for a in 0..4 {
            let az = (a as f32 * 90.0 + k as f32 * 30.0).to_radians();
            cams.push(Camera::orbit(w, h, 60f32.to_radians(), c, dist, az, el.to_radians()));
        }
    }
    cams.push(Camera::orbit(w, h, 60f32.to_radians(), c, dist, 0.3, 89f32.to_radians()));
    cams.push(Camera::orbit(w, h, 60f32.to_radians(), c, dist, 0.3, -89f32.to_radians()));
    cams
}

#[test]
fn fused_sphere_depth_maps_give_the_sphere() {
    let ctx = common::ctx();
    let (c, r) = (Vec3::new(0.3, -0.2, 0.1), 0.5f32);
    let frames: Vec<DepthFrame> =
        sphere_cameras(c, 2.0, 96, 72).into_iter().map(|cam| sphere_frame(cam, c, r)).collect();
    let voxel = 0.025;
    let lo = (c - Vec3::splat(0.7)).to_array().map(f64::from);
    let hi = (c + Vec3::splat(0.7)).to_array().map(f64::from);
    let grid = VoxelGrid::covering(lo, hi, voxel).unwrap();
    let params = TsdfParams { sdf_trunc: (5.0 * voxel) as f32, depth_trunc: 4.0, min_alpha: 0.5 };
    let tsdf = fuse_frames(&ctx, grid, params, &frames).unwrap();
    let mesh = mesh_from_tsdf(&tsdf).unwrap();
    let dist = |p: &[f32; 3]| (Vec3::from(*p) - c).length() - r;
    let err = mesh.positions.iter().map(|p| dist(p).abs()).fold(0.0f32, f32::max);
    let mean = mesh.positions.iter().map(|p| dist(p).abs()).sum::<f32>() / mesh.positions.len() as f32;
    eprintln!(
        "sphere: {} vertices, {} triangles, max |d| {err:.4}, mean {mean:.5} (voxel {voxel}), {:?}",
        mesh.positions.len(),
        mesh.triangles.len(),
        mesh.edge_report()
    );
    assert!(mesh.triangles.len() > 1000);
    assert!(err <= 2.0 * voxel as f32, "max distance from the sphere {err} > 2 voxels");
    assert!(mean <= 0.25 * voxel as f32, "mean distance {mean}");
    let e = mesh.edge_report();
    assert!(e.is_closed_oriented_manifold(), "{e:?}");
    assert_eq!(mesh.euler_characteristic(), 2);
    assert!(mesh.signed_volume() > 0.0, "faces point outwards");
    // Colours: the fused colour is the normal's.
    let col_err = mesh
        .positions
        .iter()
        .zip(&mesh.colors)
        .map(|(p, col)| {
            let nrm = (Vec3::from(*p) - c).normalize();
            (0..3).map(|q| (f32::from(col[q]) / 255.0 - 0.5 * (nrm[q] + 1.0)).abs()).fold(0.0, f32::max)
        })
        .sum::<f32>()
        / mesh.positions.len() as f32;
    assert!(col_err < 0.05, "mean colour error {col_err}");
    common::assert_validation_clean(&ctx);
}

#[test]
fn extract_mesh_defaults_coarsen_and_errors_are_clear() {
    let ctx = common::ctx();
    let (c, r) = (Vec3::new(0.0, 0.1, 0.0), 0.5f32);
    let cams = sphere_cameras(c, 2.0, 64, 48);
    let mut source = FrameList(cams.iter().map(|cam| sphere_frame(*cam, c, r)).collect());
    let options = MeshOptions { max_voxels: 60 * 60 * 60, ..Default::default() };
    let mut lines = Vec::new();
    let (mesh, report) = extract_mesh(&ctx, &mut source, &cams, &options, &mut |l| lines.push(l.to_string())).unwrap();
    // 2DGS defaults: depth_trunc = 2 × the cameras' distance from their focus point.
    assert!((report.params.depth_trunc - 4.0).abs() < 1e-3, "{}", report.params.depth_trunc);
    assert!(report.grid.voxel_count() <= options.max_voxels);
    assert!(report.grid.voxel_size > 4.0 / 1024.0, "coarsened from depth_trunc / 1024");
    assert!((f64::from(report.params.sdf_trunc) - 5.0 * report.grid.voxel_size).abs() < 1e-6);
    assert!(report.notes.iter().any(|n| n.contains("coarsening")), "{:?}", report.notes);
    assert!(lines.iter().any(|l| l.starts_with("fused view 18/18")), "{lines:?}");
    assert_eq!(report.views_with_surface, cams.len());
    let voxel = report.grid.voxel_size as f32;
    let err = mesh.positions.iter().map(|p| ((Vec3::from(*p) - c).length() - r).abs()).fold(0.0f32, f32::max);
    assert!(err <= 2.0 * voxel, "{err} vs voxel {voxel}");
    assert_eq!(mesh.euler_characteristic(), 2);

    // Frames over the memory budget are rendered again for the fusion pass: same mesh.
    let twice = MeshOptions { frame_memory_budget: 0, ..options };
    let (again, report2) = extract_mesh(&ctx, &mut source, &cams, &twice, &mut |_| {}).unwrap();
    assert!(report2.notes.iter().any(|n| n.contains("twice")), "{:?}", report2.notes);
    assert_eq!(again, mesh);

    // A requested voxel size that does not fit is an error, not a silent change.
    let fine = MeshOptions { voxel_size: Some(0.001), ..options };
    let err = extract_mesh(&ctx, &mut source, &cams, &fine, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("--voxel-size") && err.contains("--max-voxels"), "{err}");
    // No views.
    let err = extract_mesh(&ctx, &mut source, &[], &options, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("no views"), "{err}");
    // One view: no default depth truncation.
    let err = extract_mesh(&ctx, &mut source, &cams[..1], &options, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("--depth-trunc"), "{err}");
    // Nothing visible: empty frames (alpha 0 everywhere), or a depth truncation before the surface.
    let mut empty =
        FrameList(source.0.iter().map(|f| DepthFrame { alpha: vec![0.0; f.pixels()], ..f.clone() }).collect());
    let err = extract_mesh(&ctx, &mut empty, &cams, &options, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("no surface fused"), "{err}");
    let near = MeshOptions { depth_trunc: Some(1.0), ..options };
    let err = extract_mesh(&ctx, &mut source, &cams, &near, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("no surface fused"), "{err}");
    // NaN depths everywhere are no surface either.
    let mut nan =
        FrameList(source.0.iter().map(|f| DepthFrame { depth: vec![f32::NAN; f.pixels()], ..f.clone() }).collect());
    let err = extract_mesh(&ctx, &mut nan, &cams, &options, &mut |_| {}).unwrap_err().to_string();
    assert!(err.contains("no surface fused"), "{err}");
    common::assert_validation_clean(&ctx);
}

// ---------------------------------------------------------------------------------------------
// `vksplat mesh` end to end on a real scene.

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../shared/data");

fn vksplat_cli(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_vksplat"))
        .arg("--validation")
        .args(args)
        .output()
        .expect("run vksplat")
}

#[test]
fn cli_meshes_the_donut_from_orbit_cameras() {
    let dir = std::env::temp_dir().join(format!("vksplat-mesh-cli-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ply = std::path::Path::new(DATA).join("3dgs-ply-donut-sh0/donut_fused.ply");
    let scene = vksplat::io::load_ply(&ply).unwrap().scene;
    // Orbit cameras around the donut written as a 3DGS cameras.json.
    let named: Vec<vksplat::io::NamedCamera> = (0..8)
        .map(|k| vksplat::io::NamedCamera {
            id: k,
            name: format!("orbit{k}"),
            camera: scene.orbit_camera(96, 72, 45.0 * k as f32, if k % 2 == 0 { 25.0 } else { -20.0 }),
        })
        .collect();
    let cams = dir.join("cameras.json");
    vksplat::io::save_cameras_json(&cams, &named).unwrap();
    let out_path = dir.join("donut.ply");
    let (ply_s, cams_s, out_s) = (ply.to_str().unwrap(), cams.to_str().unwrap(), out_path.to_str().unwrap());
    let start = std::time::Instant::now();
    let out = vksplat_cli(&["mesh", ply_s, cams_s, "-o", out_s, "--max-voxels", "300000"]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stdout}\n{stderr}");
    eprintln!("{stdout}{stderr}wall {:.1} s", start.elapsed().as_secs_f64());
    assert!(stderr.contains("fused view 8/8") && stderr.contains("coarsening"), "{stderr}");
    let mesh = load_mesh_ply(&out_path).unwrap();
    assert!(mesh.triangles.len() > 500, "{} triangles", mesh.triangles.len());
    assert_eq!(mesh.colors.len(), mesh.positions.len());
    assert!(mesh.colors.iter().any(|c| c.iter().any(|&v| v > 20)), "the vertex colours are not all black");
    let e = mesh.edge_report();
    assert_eq!((e.non_manifold, e.misoriented), (0, 0), "{e:?}");
    // The surface lies where the Gaussians are.
    let (centre, radius) = scene.robust_bounds().unwrap();
    let far = mesh.positions.iter().filter(|p| (Vec3::from(**p) - Vec3::from(centre)).length() > 2.0 * radius).count();
    assert!(far * 100 <= mesh.positions.len(), "{far} of {} vertices far from the scene", mesh.positions.len());

    // The same scene as 2DGS surfels (converted): the surfel median depth meshes too, near the
    // same surface; without --from-3dgs the 3DGS file is refused in 2DGS mode.
    let surfel_out = dir.join("donut_2dgs.ply");
    let surfel_s = surfel_out.to_str().unwrap();
    let out = vksplat_cli(&[
        "mesh",
        ply_s,
        cams_s,
        "-o",
        surfel_s,
        "--max-voxels",
        "300000",
        "--mode",
        "2dgs",
        "--from-3dgs",
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("surfels"), "{stdout}");
    let surfel_mesh = load_mesh_ply(&surfel_out).unwrap();
    assert!(surfel_mesh.triangles.len() > 500, "{} triangles", surfel_mesh.triangles.len());
    let far =
        surfel_mesh.positions.iter().filter(|p| (Vec3::from(**p) - Vec3::from(centre)).length() > 2.0 * radius).count();
    assert!(
        far * 100 <= surfel_mesh.positions.len(),
        "{far} of {} surfel-mesh vertices far",
        surfel_mesh.positions.len()
    );
    let out = vksplat_cli(&["mesh", ply_s, cams_s, "-o", surfel_s, "--mode", "2dgs"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--from-3dgs"));

    // Errors: no cameras, cameras looking away (nothing visible), bad options; no file written.
    let empty = dir.join("empty.json");
    std::fs::write(&empty, "[]").unwrap();
    let away: Vec<vksplat::io::NamedCamera> = named
        .iter()
        .map(|n| {
            let p = n.camera.position();
            let c = Vec3::from(centre);
            let mut cam = Camera::look_at(32, 24, 30.0, 30.0, p, p + (p - c), Vec3::NEG_Y);
            cam.near = n.camera.near;
            vksplat::io::NamedCamera { camera: cam, ..n.clone() }
        })
        .collect();
    let away_path = dir.join("away.json");
    vksplat::io::save_cameras_json(&away_path, &away).unwrap();
    let bad_out = dir.join("bad.ply");
    let bad_s = bad_out.to_str().unwrap();
    for (args, needle) in [
        (vec!["mesh", ply_s, empty.to_str().unwrap(), "-o", bad_s], "no views"),
        (vec!["mesh", ply_s, away_path.to_str().unwrap(), "-o", bad_s, "--depth-trunc", "10"], "no surface fused"),
        (vec!["mesh", ply_s, cams_s, "-o", bad_s, "--voxel-size", "0"], "--voxel-size"),
        (vec!["mesh", ply_s, cams_s, "-o", dir.join("x.obj").to_str().unwrap()], ".ply"),
        (vec!["mesh", ply_s, cams_s, "-o", bad_s, "--voxel-size", "0.00001"], "--max-voxels"),
        (vec!["mesh", "/nonexistent/scene.ply", cams_s, "-o", bad_s], "/nonexistent/scene.ply"),
    ] {
        let out = vksplat_cli(&args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{args:?}: {err}");
        assert!(err.contains("error:") && err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    assert!(!bad_out.exists(), "a failed run writes no mesh");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A dataset as the view source: the lego subset's cameras (training split or all) looking at
/// the 100 Gaussians of pc_short, which sit near their focus.
#[test]
fn cli_meshes_from_dataset_views() {
    let dir = std::env::temp_dir().join(format!("vksplat-mesh-cli-ds-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let ply = std::path::Path::new(DATA).join("3dgs-ply-pc-short-truncated/pc_short.ply");
    let lego = std::path::Path::new(DATA).join("nerf-synthetic-lego-subset");
    let out_path = dir.join("m.ply");
    let (ply_s, lego_s, out_s) = (ply.to_str().unwrap(), lego.to_str().unwrap(), out_path.to_str().unwrap());
    for (views, want) in [("train", 17), ("all", 20)] {
        let args = ["mesh", ply_s, lego_s, "-o", out_s, "--downscale", "8", "--views", views, "--max-voxels", "200000"];
        let out = vksplat_cli(&args);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(out.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
        assert!(stdout.contains(&format!("views: {want} (100x100")), "{stdout}");
        let mesh = load_mesh_ply(&out_path).unwrap();
        assert!(!mesh.is_empty() && mesh.colors.len() == mesh.positions.len());
    }
    let out = vksplat_cli(&["mesh", ply_s, lego_s, "-o", out_s, "--downscale", "0"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--downscale"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The 3DGS depth source: median depth and alpha as rendered, the colour with the background
/// removed (the same frame over black and over white).
#[test]
fn gaussian_median_depth_frames_remove_the_background() {
    use vksplat::mesh::DepthSource;
    use vksplat::render::{GpuScene, RenderOptions, Renderer};
    let ctx = common::ctx();
    let ply = std::path::Path::new(DATA).join("3dgs-ply-donut-sh0/donut_fused.ply");
    let scene = vksplat::io::load_ply(&ply).unwrap().scene;
    let gpu = GpuScene::upload(&ctx, &scene).unwrap();
    let mut renderer = Renderer::new(&ctx).unwrap();
    let cam = scene.orbit_camera(48, 36, 30.0, 20.0);
    let reference = renderer.render(&gpu, &cam, &RenderOptions::default()).unwrap();
    let mut frames = Vec::new();
    for background in [[0.0; 3], [1.0, 0.5, 0.25]] {
        let options = RenderOptions { background, ..Default::default() };
        let mut source = vksplat::mesh::GaussianMedianDepth { renderer: &mut renderer, scene: &gpu, options };
        frames.push(source.render_depth(&cam).unwrap());
    }
    let (black, coloured) = (&frames[0], &frames[1]);
    assert_eq!(black.depth, reference.median_depth);
    assert_eq!(black.alpha, reference.alpha);
    let mut covered = 0;
    for p in 0..black.pixels() {
        let a = black.alpha[p];
        for q in 0..3 {
            let want = if a > 0.0 { (reference.rgb[3 * p + q] / a).clamp(0.0, 1.0) } else { 0.0 };
            assert!((black.rgb[3 * p + q] - want).abs() <= 1e-6, "pixel {p}");
            if a >= 0.5 {
                assert!(
                    (coloured.rgb[3 * p + q] - black.rgb[3 * p + q]).abs() <= 1e-4,
                    "pixel {p}: background left in"
                );
            }
        }
        covered += usize::from(a >= 0.5 && black.depth[p] > 0.0);
    }
    assert!(covered > 100, "only {covered} covered pixels");
    common::assert_validation_clean(&ctx);
}
