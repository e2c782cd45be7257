//! Triangle-mesh PLY: `save_mesh_ply` writes binary little-endian PLY (vertex `x y z` as float,
//! `red green blue` as uchar when the mesh has colours, face `vertex_indices` as a uchar-counted
//! list of int), atomically; `load_mesh_ply` reads back exactly that layout (for tests and
//! tools; other mesh PLYs are refused with a clear error rather than misread).

use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;

use super::{format_err, io_err, write_atomic};
use crate::error::{Error, Result};
use crate::mesh::TriangleMesh;

/// Writes `mesh` to `path` (temp file + rename). Refuses triangles that index past the
/// vertices, colour arrays of the wrong length and non-finite positions.
pub fn save_mesh_ply(path: impl AsRef<Path>, mesh: &TriangleMesh) -> Result<()> {
    let path = path.as_ref();
    let n = mesh.positions.len();
    if !mesh.colors.is_empty() && mesh.colors.len() != n {
        return Err(Error::InvalidArgument(format!("mesh has {} colours for {n} vertices", mesh.colors.len())));
    }
    if n > i32::MAX as usize {
        return Err(Error::InvalidArgument(format!("mesh has {n} vertices, more than a PLY int index holds")));
    }
    if let Some((i, _)) = mesh.positions.iter().enumerate().find(|(_, p)| !p.iter().all(|v| v.is_finite())) {
        return Err(Error::InvalidArgument(format!("mesh vertex {i} is not finite")));
    }
    if let Some((i, t)) = mesh.triangles.iter().enumerate().find(|(_, t)| t.iter().any(|&v| v as usize >= n)) {
        return Err(Error::InvalidArgument(format!("mesh triangle {i} {t:?} indexes past {n} vertices")));
    }
    let colors = !mesh.colors.is_empty();
    let mut header = String::from("ply\nformat binary_little_endian 1.0\ncomment written by vksplat\n");
    header += &format!("element vertex {n}\nproperty float x\nproperty float y\nproperty float z\n");
    if colors {
        header += "property uchar red\nproperty uchar green\nproperty uchar blue\n";
    }
    header += &format!("element face {}\nproperty list uchar int vertex_indices\nend_header\n", mesh.triangles.len());
    write_atomic(path, |w| {
        w.write_all(header.as_bytes())?;
        let mut row = Vec::with_capacity(15);
        for (i, p) in mesh.positions.iter().enumerate() {
            row.clear();
            for v in p {
                row.extend_from_slice(&v.to_le_bytes());
            }
            if colors {
                row.extend_from_slice(&mesh.colors[i]);
            }
            w.write_all(&row)?;
        }
        for t in &mesh.triangles {
            row.clear();
            row.push(3u8);
            for &v in t {
                row.extend_from_slice(&(v as i32).to_le_bytes());
            }
            w.write_all(&row)?;
        }
        Ok(())
    })
}

/// Reads a mesh written by [`save_mesh_ply`] (with or without colours).
pub fn load_mesh_ply(path: impl AsRef<Path>) -> Result<TriangleMesh> {
    let path = path.as_ref();
    let file = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
    let size = file.metadata().map_err(|e| io_err(path, e))?.len();
    let mut r = BufReader::new(file);
    let mut lines = Vec::new();
    let mut header_bytes = 0u64;
    loop {
        let mut line = String::new();
        let got = r.read_line(&mut line).map_err(|e| io_err(path, e))?;
        header_bytes += got as u64;
        if got == 0 || header_bytes > 1 << 16 {
            return Err(format_err(path, "PLY header without end_header"));
        }
        let line = line.trim_end().to_string();
        if line == "end_header" {
            break;
        }
        lines.push(line);
    }
    let words: Vec<Vec<&str>> = lines
        .iter()
        .map(|l| l.split_whitespace().collect())
        .filter(|w: &Vec<&str>| w.first() != Some(&"comment"))
        .collect();
    let expect = |i: usize, want: &[&str]| words.get(i).is_some_and(|w| w == want);
    if !(expect(0, &["ply"]) && expect(1, &["format", "binary_little_endian", "1.0"])) {
        return Err(format_err(path, "not a binary little-endian PLY"));
    }
    let count = |i: usize, element: &str| -> Result<u64> {
        match words.get(i).map(|w| w.as_slice()) {
            Some(["element", e, n]) if *e == element => {
                n.parse().map_err(|_| format_err(path, format!("bad {element} count {n:?}")))
            }
            _ => Err(format_err(path, format!("expected element {element} at header line {}", i + 1))),
        }
    };
    let vertices = count(2, "vertex")?;
    let xyz = ["x", "y", "z"].iter().enumerate().all(|(k, a)| expect(3 + k, &["property", "float", a]));
    let rgb = ["red", "green", "blue"].iter().enumerate().all(|(k, a)| expect(6 + k, &["property", "uchar", a]));
    let face_line = if rgb { 9 } else { 6 };
    if !xyz {
        return Err(format_err(path, "vertex properties must be float x y z [uchar red green blue]"));
    }
    let faces = count(face_line, "face")?;
    if !expect(face_line + 1, &["property", "list", "uchar", "int", "vertex_indices"]) || words.len() != face_line + 2 {
        return Err(format_err(path, "face property must be 'list uchar int vertex_indices' and nothing else"));
    }
    let row = if rgb { 15 } else { 12 };
    let need = vertices
        .checked_mul(row)
        .zip(faces.checked_mul(13))
        .and_then(|(v, f)| v.checked_add(f)?.checked_add(header_bytes));
    if need != Some(size) {
        let need = need.map_or("more than 2^64".to_string(), |n| n.to_string());
        return Err(format_err(path, format!("file is {size} bytes, the header describes {need}")));
    }
    let mut mesh = TriangleMesh::default();
    let mut buf = vec![0u8; row as usize];
    for i in 0..vertices {
        r.read_exact(&mut buf).map_err(|e| io_err(path, e))?;
        let f = |k: usize| f32::from_le_bytes([buf[4 * k], buf[4 * k + 1], buf[4 * k + 2], buf[4 * k + 3]]);
        let p = [f(0), f(1), f(2)];
        if p.iter().any(|v| !v.is_finite()) {
            return Err(format_err(path, format!("vertex {i} has a non-finite position {p:?}")));
        }
        mesh.positions.push(p);
        if rgb {
            mesh.colors.push([buf[12], buf[13], buf[14]]);
        }
    }
    let mut buf = [0u8; 13];
    for i in 0..faces {
        r.read_exact(&mut buf).map_err(|e| io_err(path, e))?;
        if buf[0] != 3 {
            return Err(format_err(path, format!("face {i} has {} vertices (only triangles are read)", buf[0])));
        }
        let idx = |k: usize| i32::from_le_bytes([buf[1 + 4 * k], buf[2 + 4 * k], buf[3 + 4 * k], buf[4 + 4 * k]]);
        let t = [idx(0), idx(1), idx(2)];
        if t.iter().any(|&v| v < 0 || v as u64 >= vertices) {
            return Err(format_err(path, format!("face {i} {t:?} indexes past {vertices} vertices")));
        }
        mesh.triangles.push(t.map(|v| v as u32));
    }
    Ok(mesh)
}
