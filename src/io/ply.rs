//! The Inria 3DGS PLY (`point_cloud.ply`): `load_ply` reads binary (little- and big-endian)
//! and ASCII files into a `GaussianScene`, mapping properties by name; `save_ply` writes the
//! exact layout the original trainer (via `plyfile`) writes, atomically.
//!
//! 2DGS (surfel) PLYs, as the 2DGS trainer writes them, are the same without `scale_2`:
//! [`load_ply_as`] with [`SplatKind::Surfel2d`] reads them (the scene's `log_scales[i][2]` is
//! set to 0 and ignored by surfel rendering), and [`save_surfel_ply`] writes them (nothing is
//! written for the third scale). [`load_ply`] is the 3DGS loader and refuses a surfel PLY; a
//! 3DGS PLY loads as surfels only when conversion is asked for
//! (`reference::surfels_from_3dgs`: drop the smallest axis).
//!
//! On disk, per vertex: `x y z [nx ny nz] f_dc_0..2 f_rest_0..M-1 opacity scale_0..2
//! rot_0..3`, in any order and with any extra scalar properties (skipped), except the extra
//! attributes of [`crate::attributes`]: property families the engine knows (`feat_0 …
//! feat_{C-1}`: feature vectors) and those a caller expects ([`load_ply_expecting`]) are read
//! into [`GaussianScene::extra`], and every saver writes a scene's extra attributes after
//! `rot_3`. `f_rest` is
//! channel-major: `f_rest_{c*(K-1) + (k-1)}` is coefficient `k` (1..K) of channel `c`; the
//! scene stores `[gaussian][coefficient][rgb]`. M = 0, 9, 24 or 45 gives SH degree 0..3.
//!
//! Every malformed input is an `Error::Format` naming the file: the declared vertex count is
//! checked against the file size before anything is allocated, and any non-finite value is
//! refused with its vertex index and property name, with one exception: an opacity logit of
//! ±inf (what SPZ decoders write for an opacity of exactly 1; the biker data's SOURCE.md asks
//! loaders to clamp) is clamped to ±[`OPACITY_LOGIT_CLAMP`] with a warning that counts them.
//! NaN opacities and out-of-range finite values are still refused. Data after the declared vertices is
//! ignored with a warning. Elements before `vertex` are skipped (binary: only if they have
//! no list properties); elements after it are ignored with a warning.

use std::fs::File;
use std::io::{BufRead, BufReader, Read, Write};
use std::path::Path;

use super::{format_err, io_err, write_atomic};
use crate::attributes::{known_ply_family, known_ply_single, AttributeData, AttributeSpec};
use crate::error::{Error, Result};
use crate::scene::{sh_coeffs, GaussianScene, SplatKind};

/// A loaded PLY: the scene, the normals if the file had `nx ny nz` (only so that saving
/// round-trips; 3DGS writes zeros), and non-fatal remarks (e.g. trailing data).
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedPly {
    pub scene: GaussianScene,
    pub normals: Option<Vec<[f32; 3]>>,
    pub warnings: Vec<String>,
    /// What the scene holds: `Gaussian3d` for an Inria PLY, `Surfel2d` for a 2DGS PLY or a
    /// converted 3DGS one ([`load_ply_as`]).
    pub kind: SplatKind,
}

/// The header may not be longer than this (a real 3DGS header is ~1.5 KiB).
const MAX_HEADER_BYTES: u64 = 1 << 20;
/// Binary records are read this many at a time.
const CHUNK_RECORDS: usize = 4096;
/// An opacity logit of ±inf (an opacity of exactly 1 or 0 run through the logit, as SPZ
/// decoders write for alpha byte 255) is clamped to ±this, with a warning. sigmoid(30) is 1 in
/// f32 and sigmoid(-30) ≈ 9e-14, so the Gaussian renders the same.
pub const OPACITY_LOGIT_CLAMP: f32 = 30.0;

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Encoding {
    Ascii,
    LittleEndian,
    BigEndian,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl Scalar {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Scalar::I8,
            "uchar" | "uint8" => Scalar::U8,
            "short" | "int16" => Scalar::I16,
            "ushort" | "uint16" => Scalar::U16,
            "int" | "int32" => Scalar::I32,
            "uint" | "uint32" => Scalar::U32,
            "float" | "float32" => Scalar::F32,
            "double" | "float64" => Scalar::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Scalar::I8 | Scalar::U8 => 1,
            Scalar::I16 | Scalar::U16 => 2,
            Scalar::I32 | Scalar::U32 | Scalar::F32 => 4,
            Scalar::F64 => 8,
        }
    }

    fn name(self) -> &'static str {
        match self {
            Scalar::I8 => "char",
            Scalar::U8 => "uchar",
            Scalar::I16 => "short",
            Scalar::U16 => "ushort",
            Scalar::I32 => "int",
            Scalar::U32 => "uint",
            Scalar::F32 => "float",
            Scalar::F64 => "double",
        }
    }
}

#[derive(Clone, Debug)]
enum PropKind {
    Scalar(Scalar),
    List,
}

#[derive(Clone, Debug)]
struct Property {
    name: String,
    kind: PropKind,
}

#[derive(Clone, Debug)]
struct Element {
    name: String,
    count: u64,
    props: Vec<Property>,
}

impl Element {
    /// Bytes per binary row, or None if a property is a list (variable size).
    fn row_size(&self) -> Option<u64> {
        self.props
            .iter()
            .map(|p| match p.kind {
                PropKind::Scalar(s) => Some(s.size() as u64),
                PropKind::List => None,
            })
            .sum()
    }
}

struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Bytes up to and including the `end_header` line.
    len: u64,
}

/// Reads and parses the header; leaves `reader` at the first data byte.
fn parse_header<R: BufRead>(reader: &mut R, path: &Path) -> Result<Header> {
    let mut limited = reader.take(MAX_HEADER_BYTES);
    let mut line = Vec::new();
    let mut len = 0u64;
    let mut lineno = 0usize;
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        line.clear();
        let n = limited.read_until(b'\n', &mut line).map_err(|e| io_err(path, e))?;
        len += n as u64;
        lineno += 1;
        let complete = line.last() == Some(&b'\n');
        if lineno == 1 {
            if n == 0 {
                return Err(format_err(path, "not a PLY file (the file is empty)"));
            }
            let first = line.strip_suffix(b"\n").unwrap_or(&line);
            let first = first.strip_suffix(b"\r").unwrap_or(first);
            if !complete || first != b"ply" {
                return Err(format_err(path, "not a PLY file (the first line is not 'ply')"));
            }
            continue;
        }
        if !complete {
            return Err(format_err(
                path,
                format!("PLY header has no 'end_header' line (file ends or header exceeds {} bytes)", MAX_HEADER_BYTES),
            ));
        }
        let text = std::str::from_utf8(&line)
            .map_err(|_| format_err(path, format!("PLY header line {lineno} is not valid text")))?;
        let bad = |what: &str| format_err(path, format!("PLY header line {lineno} ('{}'): {what}", text.trim_end()));
        let words: Vec<&str> = text.split_whitespace().collect();
        match words.first().copied() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                if encoding.is_some() {
                    return Err(bad("second 'format' line"));
                }
                if words.len() != 3 {
                    return Err(bad("expected 'format <encoding> 1.0'"));
                }
                encoding = Some(match words[1] {
                    "ascii" => Encoding::Ascii,
                    "binary_little_endian" => Encoding::LittleEndian,
                    "binary_big_endian" => Encoding::BigEndian,
                    _ => return Err(bad("unknown encoding (ascii, binary_little_endian, binary_big_endian)")),
                });
                if words[2] != "1.0" {
                    return Err(bad("unsupported PLY version (only 1.0)"));
                }
            }
            Some("element") => {
                if words.len() != 3 {
                    return Err(bad("expected 'element <name> <count>'"));
                }
                if elements.iter().any(|e| e.name == words[1]) {
                    return Err(bad("element declared twice"));
                }
                let count = words[2]
                    .parse::<u64>()
                    .ok()
                    .filter(|_| words[2].bytes().all(|b| b.is_ascii_digit()))
                    .ok_or_else(|| bad("element count is not an integer in 0..=2^64-1"))?;
                elements.push(Element { name: words[1].to_string(), count, props: Vec::new() });
            }
            Some("property") => {
                let element = elements.last_mut().ok_or_else(|| bad("property before any element"))?;
                let (kind, name) = if words.get(1) == Some(&"list") {
                    if words.len() != 5 {
                        return Err(bad("expected 'property list <count type> <item type> <name>'"));
                    }
                    for t in &words[2..4] {
                        if Scalar::parse(t).is_none() {
                            return Err(bad("unknown property type"));
                        }
                    }
                    (PropKind::List, words[4])
                } else {
                    if words.len() != 3 {
                        return Err(bad("expected 'property <type> <name>'"));
                    }
                    let t = Scalar::parse(words[1]).ok_or_else(|| bad("unknown property type"))?;
                    (PropKind::Scalar(t), words[2])
                };
                element.props.push(Property { name: name.to_string(), kind });
            }
            Some("end_header") => break,
            Some(_) => return Err(bad("unknown header keyword")),
        }
    }
    let encoding = encoding.ok_or_else(|| format_err(path, "PLY header has no 'format' line"))?;
    Ok(Header { encoding, elements, len })
}

/// Where each Gaussian parameter sits in the canonical Inria order (the order `save_ply`
/// writes): x y z nx ny nz f_dc_0..2 f_rest_0..M-1 opacity scale_0..2 rot_0..3.
struct Slots {
    rest: usize,
}

impl Slots {
    fn count(&self) -> usize {
        17 + self.rest
    }

    fn names(&self) -> Vec<String> {
        let mut v: Vec<String> =
            ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"].iter().map(|s| s.to_string()).collect();
        v.extend((0..self.rest).map(|i| format!("f_rest_{i}")));
        v.push("opacity".into());
        v.extend((0..3).map(|i| format!("scale_{i}")));
        v.extend((0..4).map(|i| format!("rot_{i}")));
        v
    }
}

/// `f_rest_<n>` → n (strict decimal, no sign).
fn f_rest_index(name: &str) -> Option<usize> {
    let digits = name.strip_prefix("f_rest_")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// SH degree for a number of `f_rest` properties.
fn degree_for_rest(rest: usize) -> Option<u32> {
    (0..=3).find(|&d| 3 * (sh_coeffs(d) - 1) == rest)
}

/// `<prefix>_<n>` → (prefix, n) (strict decimal after the last underscore).
fn indexed_property(name: &str) -> Option<(&str, usize)> {
    let (prefix, digits) = name.rsplit_once('_')?;
    if prefix.is_empty() || digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    Some((prefix, digits.parse().ok()?))
}

/// The extra attributes of a vertex element: the `expected` ones (each of their properties
/// must be present), then every property family `<prefix>_0 … <prefix>_{C-1}` of a prefix the
/// engine knows ([`crate::attributes::known_ply_family`]) that is not expected, in order of first
/// appearance. A family with a gap is an error naming the missing property.
fn extra_attributes(vertex: &Element, path: &Path, expected: &[AttributeSpec]) -> Result<Vec<AttributeSpec>> {
    let mut out = Vec::new();
    for spec in expected {
        let names = spec.ply_names();
        if names.is_empty() {
            return Err(format_err(path, format!("attribute {:?} is not stored in PLY files", spec.name)));
        }
        let missing: Vec<&String> = names.iter().filter(|n| !vertex.props.iter().any(|p| &p.name == *n)).collect();
        if !missing.is_empty() {
            let list: Vec<&str> = missing.iter().map(|s| s.as_str()).collect();
            return Err(format_err(
                path,
                format!("attribute {:?}: missing vertex properties {}", spec.name, list.join(", ")),
            ));
        }
        out.push(spec.clone());
    }
    let expected_prefix = |prefix: &str| {
        expected.iter().any(|s| matches!(&s.ply, crate::attributes::PlyNames::Indexed(p) if p == prefix))
    };
    let mut families: Vec<(String, Vec<usize>)> = Vec::new();
    for p in &vertex.props {
        let Some((prefix, i)) = indexed_property(&p.name) else { continue };
        if known_ply_family(prefix, 1).is_none() || expected_prefix(prefix) {
            continue;
        }
        match families.iter_mut().find(|(f, _)| f == prefix) {
            Some((_, seen)) => seen.push(i),
            None => families.push((prefix.to_string(), vec![i])),
        }
    }
    let known: Vec<AttributeSpec> = families
        .into_iter()
        .map(|(prefix, mut seen)| {
            seen.sort_unstable();
            seen.dedup();
            if let Some((pos, _)) = seen.iter().enumerate().find(|&(pos, &i)| pos != i) {
                return Err(format_err(
                    path,
                    format!(
                        "the {prefix}_* properties are not {prefix}_0..{prefix}_{}: {prefix}_{pos} is missing",
                        seen.len() - 1
                    ),
                ));
            }
            let width = u32::try_from(seen.len()).map_err(|_| format_err(path, "too many properties"))?;
            known_ply_family(&prefix, width).ok_or_else(|| format_err(path, "internal: unknown family"))
        })
        .collect::<Result<_>>()?;
    out.extend(known);
    for p in &vertex.props {
        if let Some(spec) = known_ply_single(&p.name) {
            if !out.iter().any(|s| s.name == spec.name) {
                out.push(spec);
            }
        }
    }
    Ok(out)
}

/// How to read one vertex: per file property (in file order) its type and, if it is a
/// Gaussian parameter, its slot (the core slots first, then the extra attributes' floats).
struct Layout {
    props: Vec<(Scalar, Option<usize>)>,
    slots: Slots,
    slot_names: Vec<String>,
    /// Extra attributes read after the core slots, in slot order.
    extras: Vec<AttributeSpec>,
    degree: u32,
    has_normals: bool,
    /// `scale_2` is absent: a 2DGS (surfel) file.
    surfel: bool,
    record_size: usize,
}

fn vertex_layout(vertex: &Element, path: &Path, expected: &[AttributeSpec]) -> Result<Layout> {
    // Count the f_rest properties first: the slots of the fields after them depend on it.
    let mut rest_seen = Vec::new();
    for p in &vertex.props {
        if let Some(i) = f_rest_index(&p.name) {
            rest_seen.push(i);
        }
    }
    let rest = rest_seen.len();
    let degree = degree_for_rest(rest).ok_or_else(|| {
        format_err(path, format!("{rest} f_rest properties fit no SH degree (0, 9, 24 or 45 expected for degree 0..3)"))
    })?;
    rest_seen.sort_unstable();
    if let Some((pos, _)) = rest_seen.iter().enumerate().find(|&(pos, &i)| pos != i) {
        return Err(format_err(
            path,
            format!("the {rest} f_rest properties are not f_rest_0..f_rest_{}: f_rest_{pos} is missing", rest - 1),
        ));
    }
    let slots = Slots { rest };
    let extras = extra_attributes(vertex, path, expected)?;
    let mut slot_names = slots.names();
    slot_names.extend(extras.iter().flat_map(|a| a.ply_names()));
    let mut seen = vec![false; slot_names.len()];
    let mut props = Vec::with_capacity(vertex.props.len());
    let mut record_size = 0usize;
    for p in &vertex.props {
        let scalar = match p.kind {
            PropKind::Scalar(s) => s,
            PropKind::List => {
                return Err(format_err(
                    path,
                    format!("list property '{}' in element 'vertex' is not supported", p.name),
                ))
            }
        };
        record_size += scalar.size();
        let slot = slot_names.iter().position(|n| *n == p.name);
        if let Some(s) = slot {
            if seen[s] {
                return Err(format_err(path, format!("property '{}' is declared twice", p.name)));
            }
            seen[s] = true;
            if scalar != Scalar::F32 && scalar != Scalar::F64 {
                return Err(format_err(
                    path,
                    format!("property '{}' has type {}; it must be float or double", p.name, scalar.name()),
                ));
            }
        }
        props.push((scalar, slot));
    }
    let normals_present = seen[3..6].iter().filter(|&&b| b).count();
    if normals_present != 0 && normals_present != 3 {
        return Err(format_err(path, "only some of nx, ny, nz are present (all three or none)"));
    }
    let scale_2 = slots.count() - 5;
    let surfel = !seen[scale_2];
    let missing: Vec<&str> = seen
        .iter()
        .enumerate()
        .filter(|&(s, &b)| !b && !(3..6).contains(&s) && s != scale_2)
        .map(|(s, _)| slot_names[s].as_str())
        .collect();
    if !missing.is_empty() {
        return Err(format_err(path, format!("missing required vertex properties: {}", missing.join(", "))));
    }
    Ok(Layout { props, slots, slot_names, extras, degree, has_normals: normals_present == 3, surfel, record_size })
}

/// Collects decoded records into the scene.
struct Builder {
    scene: GaussianScene,
    normals: Option<Vec<[f32; 3]>>,
    rest: usize,
    /// Vertices whose opacity was ±inf and clamped: (count, first vertex index).
    clamped_opacity: (u64, u64),
}

impl Builder {
    fn new(layout: &Layout, count: usize) -> Self {
        let k = sh_coeffs(layout.degree);
        Builder {
            scene: GaussianScene {
                means: Vec::with_capacity(count),
                log_scales: Vec::with_capacity(count),
                quats: Vec::with_capacity(count),
                opacity_logits: Vec::with_capacity(count),
                sh_degree: layout.degree,
                sh: Vec::with_capacity(count * k * 3),
                extra: layout
                    .extras
                    .iter()
                    .map(|spec| AttributeData {
                        spec: spec.clone(),
                        values: Vec::with_capacity(count * spec.width as usize),
                    })
                    .collect(),
            },
            normals: layout.has_normals.then(|| Vec::with_capacity(count)),
            rest: layout.slots.rest,
            clamped_opacity: (0, 0),
        }
    }

    /// The value to store for a non-finite `value` read for `slot` of `vertex`: an infinite
    /// opacity logit is clamped to ±OPACITY_LOGIT_CLAMP (counted), anything else is refused.
    fn non_finite(&mut self, path: &Path, layout: &Layout, vertex: u64, slot: usize, value: f64) -> Result<f32> {
        if value.is_infinite() && layout.slot_names[slot] == "opacity" {
            if self.clamped_opacity.0 == 0 {
                self.clamped_opacity.1 = vertex;
            }
            self.clamped_opacity.0 += 1;
            return Ok(OPACITY_LOGIT_CLAMP.copysign(value as f32));
        }
        Err(non_finite(path, layout, vertex, slot, value))
    }

    /// The warning for clamped opacities, if any.
    fn warning(&self) -> Option<String> {
        let (count, first) = self.clamped_opacity;
        (count > 0).then(|| {
            format!(
                "{count} vertices have an infinite opacity logit (first: vertex {first}); clamped to ±{OPACITY_LOGIT_CLAMP}"
            )
        })
    }

    /// `v` is one record in slot order.
    fn push(&mut self, v: &[f32]) {
        let s = &mut self.scene;
        s.means.push([v[0], v[1], v[2]]);
        if let Some(n) = &mut self.normals {
            n.push([v[3], v[4], v[5]]);
        }
        let per_channel = self.rest / 3; // K - 1
        for k in 0..=per_channel {
            for c in 0..3 {
                s.sh.push(if k == 0 { v[6 + c] } else { v[9 + c * per_channel + (k - 1)] });
            }
        }
        let o = 9 + self.rest;
        s.opacity_logits.push(v[o]);
        s.log_scales.push([v[o + 1], v[o + 2], v[o + 3]]);
        s.quats.push([v[o + 4], v[o + 5], v[o + 6], v[o + 7]]);
        let mut at = o + 8;
        for a in &mut s.extra {
            let w = a.spec.width as usize;
            a.values.extend_from_slice(&v[at..at + w]);
            at += w;
        }
    }
}

fn non_finite(path: &Path, layout: &Layout, vertex: u64, slot: usize, value: f64) -> Error {
    let what =
        if value.is_finite() { format!("{value:e} is out of float range") } else { format!("{value} is not finite") };
    format_err(path, format!("vertex {vertex}, property '{}': {what}", layout.slot_names[slot]))
}

/// Loads an Inria 3DGS PLY (see the module doc for what is accepted). A 2DGS PLY (no
/// `scale_2`) is refused: load it with [`load_ply_as`].
pub fn load_ply(path: impl AsRef<Path>) -> Result<LoadedPly> {
    load_ply_as(path, SplatKind::Gaussian3d, false)
}

/// Loads a PLY as `kind`:
/// - `Gaussian3d`: an Inria 3DGS PLY; a 2DGS PLY is an error (render it in 2DGS mode).
/// - `Surfel2d`: a 2DGS PLY (`scale_0`, `scale_1`, no `scale_2`; `log_scales[i][2]` is set to
///   0 and ignored). A 3DGS PLY is an error unless `from_3dgs`, which converts it with
///   [`crate::reference::surfels_from_3dgs`] (the smallest axis becomes the normal; a warning
///   says so); `from_3dgs` on a 2DGS PLY is an error (nothing to convert).
///
/// A surfel whose tangent scale `exp(scale_0)` or `exp(scale_1)` is not a normal positive f32
/// (log-scale below ≈ −87.3) has zero area: no ray hits it, its normal and scale gradients
/// vanish, and it can never recover in training. Such a file is refused, naming the vertex.
pub fn load_ply_as(path: impl AsRef<Path>, kind: SplatKind, from_3dgs: bool) -> Result<LoadedPly> {
    let loaded = load_ply_kind(path.as_ref(), kind, from_3dgs)?;
    if loaded.kind == SplatKind::Surfel2d {
        check_surfel_area(path.as_ref(), &loaded.scene)?;
    }
    Ok(loaded)
}

/// The first surfel of `scene` with a zero-area disk (a tangent scale that underflows), as an
/// error naming it.
pub(crate) fn check_surfel_area(path: &Path, scene: &GaussianScene) -> Result<()> {
    for (i, ls) in scene.log_scales.iter().enumerate() {
        for (axis, &l) in ls[..2].iter().enumerate() {
            let s = l.exp();
            if s.is_nan() || s < f32::MIN_POSITIVE {
                return Err(format_err(
                    path,
                    format!(
                        "vertex {i}: zero-area surfel: tangent log-scale {axis} is {l} (exp = {s:e} is below the                          smallest normal f32); a surfel needs two positive tangent scales"
                    ),
                ));
            }
        }
    }
    Ok(())
}

fn load_ply_kind(path: &Path, kind: SplatKind, from_3dgs: bool) -> Result<LoadedPly> {
    let mut loaded = load_ply_detect(path)?;
    match (kind, loaded.kind) {
        (SplatKind::Gaussian3d, SplatKind::Surfel2d) => Err(format_err(
            path,
            "this is a 2DGS (surfel) PLY (scale_0, scale_1 and no scale_2); render it in 2DGS mode \
             (vksplat render --mode 2dgs)",
        )),
        (SplatKind::Surfel2d, SplatKind::Gaussian3d) if !from_3dgs => Err(format_err(
            path,
            "this is a 3DGS PLY (it has scale_2), not a 2DGS one; to render it as surfels, ask for the \
             conversion (vksplat render --mode 2dgs --from-3dgs: each Gaussian's smallest axis becomes \
             the surfel normal)",
        )),
        (SplatKind::Surfel2d, SplatKind::Surfel2d) if from_3dgs => Err(format_err(
            path,
            "this is already a 2DGS (surfel) PLY (no scale_2): there is nothing to convert; drop --from-3dgs",
        )),
        (SplatKind::Surfel2d, SplatKind::Gaussian3d) => {
            loaded.scene = crate::reference::surfels_from_3dgs(&loaded.scene);
            loaded.kind = SplatKind::Surfel2d;
            loaded.warnings.push(format!(
                "converted {} 3DGS Gaussians to surfels (smallest axis dropped, it becomes the normal)",
                loaded.scene.len()
            ));
            Ok(loaded)
        }
        _ => Ok(loaded),
    }
}

/// Loads either layout as it is, `kind` saying which it was (3DGS with `scale_2`, 2DGS
/// without), with [`load_ply_as`]'s checks for that kind (a zero-area surfel is an error). For
/// tools that take whichever the file holds (`vksplat render`/`mesh` without `--mode`, `eval`).
pub fn load_ply_auto(path: impl AsRef<Path>) -> Result<LoadedPly> {
    let loaded = load_ply_detect(path.as_ref())?;
    if loaded.kind == SplatKind::Surfel2d {
        check_surfel_area(path.as_ref(), &loaded.scene)?;
    }
    Ok(loaded)
}

/// [`load_ply_auto`] that also reads the extra attributes `expected` (each of their PLY
/// properties must be present; an error names the missing ones). Known families (`feat_*`) are
/// read either way.
pub fn load_ply_expecting(path: impl AsRef<Path>, expected: &[AttributeSpec]) -> Result<LoadedPly> {
    let loaded = load_ply_detect_expecting(path.as_ref(), expected)?;
    if loaded.kind == SplatKind::Surfel2d {
        check_surfel_area(path.as_ref(), &loaded.scene)?;
    }
    Ok(loaded)
}

/// Loads either layout as it is (no conversion); `kind` says which it was (3DGS with
/// `scale_2`, 2DGS without). For tools that describe a file (`vksplat info`).
pub fn load_ply_detect(path: &Path) -> Result<LoadedPly> {
    load_ply_detect_expecting(path, &[])
}

fn load_ply_detect_expecting(path: &Path, expected: &[AttributeSpec]) -> Result<LoadedPly> {
    let file = File::open(path).map_err(|e| io_err(path, e))?;
    let meta = file.metadata().map_err(|e| io_err(path, e))?;
    if meta.is_dir() {
        return Err(format_err(path, "is a folder, not a PLY file"));
    }
    if !meta.is_file() {
        // A pipe, FIFO or device has no length to check the header against: read it whole.
        let mut bytes = Vec::new();
        let mut file = file;
        file.read_to_end(&mut bytes).map_err(|e| io_err(path, e))?;
        let len = bytes.len() as u64;
        return load_ply_from(std::io::Cursor::new(bytes), len, path, expected);
    }
    load_ply_from(BufReader::with_capacity(1 << 20, file), meta.len(), path, expected)
}

/// Parses a PLY of `file_len` bytes from `reader` (`path` names it in errors).
fn load_ply_from<R: BufRead>(
    mut reader: R,
    file_len: u64,
    path: &Path,
    expected: &[AttributeSpec],
) -> Result<LoadedPly> {
    let header = parse_header(&mut reader, path)?;
    let body_len = file_len.saturating_sub(header.len);

    let vi = header
        .elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| format_err(path, "PLY header declares no 'vertex' element"))?;
    let vertex = &header.elements[vi];
    if vertex.count == 0 {
        return Err(format_err(path, "PLY declares 0 vertices"));
    }
    let layout = vertex_layout(vertex, path, expected)?;
    let mut warnings = Vec::new();
    let after: Vec<&str> = header.elements[vi + 1..].iter().map(|e| e.name.as_str()).collect();
    if !after.is_empty() {
        warnings.push(format!("elements after 'vertex' ignored: {}", after.join(", ")));
    }

    let (scene_builder, read_end) = match header.encoding {
        Encoding::Ascii => {
            // Lower bound on the data: every value takes at least one character plus a
            // separator, so a count that cannot fit is refused before allocating.
            let min = (vertex.count as u128) * (layout.props.len() as u128) * 2 - 1;
            if min > body_len as u128 {
                return Err(format_err(
                    path,
                    format!(
                        "header declares {} vertices of {} values, which needs at least {min} bytes of ASCII data, but only {body_len} bytes follow the header",
                        vertex.count,
                        layout.props.len()
                    ),
                ));
            }
            let b = read_ascii(&mut reader, path, &header.elements[..vi], vertex.count, &layout)?;
            (b, None)
        }
        Encoding::LittleEndian | Encoding::BigEndian => {
            let mut skip = 0u128;
            for e in &header.elements[..vi] {
                let row = e.row_size().ok_or_else(|| {
                    format_err(
                        path,
                        format!("element '{}' before 'vertex' has list properties; cannot skip it", e.name),
                    )
                })?;
                skip += e.count as u128 * row as u128;
            }
            let need = skip + vertex.count as u128 * layout.record_size as u128;
            if need > body_len as u128 {
                return Err(format_err(
                    path,
                    format!(
                        "truncated or lying header: it declares {} vertices of {} bytes ({need} bytes of data), but only {body_len} bytes follow the header",
                        vertex.count, layout.record_size
                    ),
                ));
            }
            let skip = skip as u64; // <= body_len
            let skipped =
                std::io::copy(&mut (&mut reader).take(skip), &mut std::io::sink()).map_err(|e| io_err(path, e))?;
            if skipped != skip {
                return Err(format_err(path, "file ended while skipping elements before 'vertex'"));
            }
            let big = header.encoding == Encoding::BigEndian;
            let b = read_binary(&mut reader, path, vertex.count, &layout, big)?;
            (b, Some(need as u64))
        }
    };

    if after.is_empty() {
        match read_end {
            Some(end) if body_len > end => {
                warnings.push(format!("{} bytes after the {} declared vertices ignored", body_len - end, vertex.count))
            }
            Some(_) => {}
            None => {
                if has_non_whitespace(&mut reader, path)? {
                    warnings.push(format!("data after the {} declared vertices ignored", vertex.count));
                }
            }
        }
    }
    warnings.extend(scene_builder.warning());
    let kind = if layout.surfel { SplatKind::Surfel2d } else { SplatKind::Gaussian3d };
    Ok(LoadedPly { scene: scene_builder.scene, normals: scene_builder.normals, warnings, kind })
}

fn read_binary<R: Read>(reader: &mut R, path: &Path, count: u64, layout: &Layout, big: bool) -> Result<Builder> {
    // `count` fits in memory: the caller checked count * record_size against the file size.
    let mut builder = Builder::new(layout, count as usize);
    // Only the properties that are parameters, as (byte offset, is double, slot).
    let mut fields = Vec::new();
    let mut offset = 0usize;
    for &(scalar, slot) in &layout.props {
        if let Some(s) = slot {
            fields.push((offset, scalar == Scalar::F64, s));
        }
        offset += scalar.size();
    }
    let rs = layout.record_size;
    let mut buf = vec![0u8; rs * CHUNK_RECORDS.min(count as usize)];
    let mut values = vec![0f32; layout.slot_names.len()];
    let mut index = 0u64;
    while index < count {
        let n = CHUNK_RECORDS.min((count - index) as usize);
        let chunk = &mut buf[..n * rs];
        reader.read_exact(chunk).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                format_err(path, format!("truncated: file ends within vertices {index}..{}", index + n as u64))
            } else {
                io_err(path, e)
            }
        })?;
        for record in chunk.chunks_exact(rs) {
            for &(off, double, slot) in &fields {
                let v = if double {
                    let mut b = [0u8; 8];
                    b.copy_from_slice(&record[off..off + 8]);
                    let d = if big { f64::from_be_bytes(b) } else { f64::from_le_bytes(b) };
                    let f = d as f32;
                    if !f.is_finite() {
                        builder.non_finite(path, layout, index, slot, d)?
                    } else {
                        f
                    }
                } else {
                    let mut b = [0u8; 4];
                    b.copy_from_slice(&record[off..off + 4]);
                    let f = if big { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) };
                    if !f.is_finite() {
                        builder.non_finite(path, layout, index, slot, f as f64)?
                    } else {
                        f
                    }
                };
                values[slot] = v;
            }
            builder.push(&values);
            index += 1;
        }
    }
    Ok(builder)
}

/// Reads one line of at most `max` bytes into `line`; Ok(false) at end of file.
fn read_line_bounded<R: BufRead>(reader: &mut R, path: &Path, line: &mut String, max: u64, what: &str) -> Result<bool> {
    line.clear();
    let n = reader.take(max).read_line(line).map_err(|e| {
        if e.kind() == std::io::ErrorKind::InvalidData {
            format_err(path, format!("{what}: not valid UTF-8 text"))
        } else {
            io_err(path, e)
        }
    })?;
    if n as u64 == max && !line.ends_with('\n') {
        return Err(format_err(path, format!("{what}: line longer than {max} bytes")));
    }
    Ok(n > 0)
}

fn read_ascii<R: BufRead>(
    reader: &mut R,
    path: &Path,
    before: &[Element],
    count: u64,
    layout: &Layout,
) -> Result<Builder> {
    let mut line = String::new();
    for e in before {
        let max = 64 + 64 * e.props.len() as u64 * 1024;
        for i in 0..e.count {
            let what = format!("element '{}' row {i}", e.name);
            if !read_line_bounded(reader, path, &mut line, max, &what)? {
                return Err(format_err(path, format!("{what}: file ends early")));
            }
        }
    }
    // Count fits: the caller checked count * values * 2 against the file size.
    let mut builder = Builder::new(layout, count as usize);
    let mut values = vec![0f32; layout.slot_names.len()];
    let nprops = layout.props.len();
    let max = 64 + 64 * nprops as u64;
    for index in 0..count {
        let what = format!("vertex {index}");
        if !read_line_bounded(reader, path, &mut line, max, &what)? {
            return Err(format_err(path, format!("truncated: ASCII data ends after {index} of {count} vertices")));
        }
        let mut tokens = line.split_whitespace();
        for (got, &(scalar, slot)) in layout.props.iter().enumerate() {
            let Some(tok) = tokens.next() else {
                return Err(format_err(path, format!("vertex {index}: {got} values on the line, {nprops} expected")));
            };
            if let Some(s) = slot {
                let parsed = if scalar == Scalar::F64 {
                    tok.parse::<f64>().ok()
                } else {
                    tok.parse::<f32>().ok().map(f64::from)
                };
                let d = parsed.ok_or_else(|| {
                    format_err(
                        path,
                        format!("vertex {index}, property '{}': '{tok}' is not a number", layout.slot_names[s]),
                    )
                })?;
                let mut f = d as f32;
                if !f.is_finite() {
                    // Report what was written ("1e39" is out of range, "inf" not finite).
                    let written = tok.parse::<f64>().unwrap_or(d);
                    f = builder.non_finite(path, layout, index, s, written)?;
                }
                values[s] = f;
            }
        }
        let extra = tokens.count();
        if extra > 0 {
            return Err(format_err(
                path,
                format!("vertex {index}: {} values on the line, {nprops} expected", nprops + extra),
            ));
        }
        builder.push(&values);
    }
    Ok(builder)
}

/// True if anything but whitespace remains in `reader`.
fn has_non_whitespace<R: BufRead>(reader: &mut R, path: &Path) -> Result<bool> {
    loop {
        let buf = reader.fill_buf().map_err(|e| io_err(path, e))?;
        if buf.is_empty() {
            return Ok(false);
        }
        if buf.iter().any(|b| !b.is_ascii_whitespace()) {
            return Ok(true);
        }
        let n = buf.len();
        reader.consume(n);
    }
}

/// The header `plyfile` writes for the Inria layout with `count` vertices and SH `degree`,
/// then the properties of the scene's extra attributes.
fn inria_header(count: usize, scene: &GaussianScene, surfel: bool) -> String {
    let mut h = format!("ply\nformat binary_little_endian 1.0\nelement vertex {count}\n");
    for name in written_names(scene, surfel) {
        h.push_str("property float ");
        h.push_str(&name);
        h.push('\n');
    }
    h.push_str("end_header\n");
    h
}

/// The properties written, in order: the Inria layout, without `scale_2` for surfels, then
/// each extra attribute's properties (`feat_0 …`) in schema order.
fn written_names(scene: &GaussianScene, surfel: bool) -> Vec<String> {
    let mut names = Slots { rest: 3 * (sh_coeffs(scene.sh_degree) - 1) }.names();
    if surfel {
        names.retain(|n| n != "scale_2");
    }
    names.extend(scene.extra.iter().flat_map(|a| a.spec.ply_names()));
    names
}

/// Writes a surfel scene as a 2DGS PLY: the layout of [`save_ply`] without `scale_2` (the
/// 2DGS trainer's file; `log_scales[i][2]` is not written). Same checks and atomic write.
pub fn save_surfel_ply(path: impl AsRef<Path>, scene: &GaussianScene, normals: Option<&[[f32; 3]]>) -> Result<()> {
    save_ply_layout(path.as_ref(), scene, normals, true)
}

/// Writes `scene` as an Inria 3DGS PLY (binary little-endian, properties `x y z nx ny nz
/// f_dc_* f_rest_* opacity scale_* rot_*`, header as `plyfile` writes it). `normals` are
/// written as given, zeros when None (as the 3DGS trainer does). The file appears
/// atomically (temporary `<path>.tmp-<pid>`, fsync, rename).
///
/// Refuses (`Error::InvalidArgument`) an inconsistent or empty scene, normals of the wrong
/// length, and non-finite values (which `load_ply` would refuse to read back).
pub fn save_ply(path: impl AsRef<Path>, scene: &GaussianScene, normals: Option<&[[f32; 3]]>) -> Result<()> {
    save_ply_layout(path.as_ref(), scene, normals, false)
}

fn save_ply_layout(path: &Path, scene: &GaussianScene, normals: Option<&[[f32; 3]]>, surfel: bool) -> Result<()> {
    scene.validate()?;
    let n = scene.len();
    if n == 0 {
        return Err(Error::InvalidArgument(format!(
            "save_ply {}: the scene is empty (a 0-vertex PLY cannot be loaded back)",
            path.display()
        )));
    }
    if let Some(nm) = normals {
        if nm.len() != n {
            return Err(Error::InvalidArgument(format!(
                "save_ply {}: {} normals for {n} Gaussians",
                path.display(),
                nm.len()
            )));
        }
    }
    let k = scene.coeffs();
    let names = written_names(scene, surfel);
    let record = |i: usize, v: &mut Vec<f32>| {
        v.clear();
        v.extend_from_slice(&scene.means[i]);
        v.extend_from_slice(&normals.map_or([0.0; 3], |nm| nm[i]));
        let sh = scene.sh_of(i);
        v.extend_from_slice(&sh[..3]);
        for c in 0..3 {
            for kk in 1..k {
                v.push(sh[kk * 3 + c]);
            }
        }
        v.push(scene.opacity_logits[i]);
        v.extend_from_slice(&scene.log_scales[i][..if surfel { 2 } else { 3 }]);
        v.extend_from_slice(&scene.quats[i]);
        for a in scene.extra.iter().filter(|a| !a.spec.ply_names().is_empty()) {
            let w = a.spec.width as usize;
            v.extend_from_slice(&a.values[i * w..(i + 1) * w]);
        }
    };
    let mut values = Vec::with_capacity(names.len());
    for i in 0..n {
        record(i, &mut values);
        if let Some(j) = values.iter().position(|x| !x.is_finite()) {
            return Err(Error::InvalidArgument(format!(
                "save_ply {}: Gaussian {i}, property '{}' is {} (not finite)",
                path.display(),
                names[j],
                values[j]
            )));
        }
    }
    let header = inria_header(n, scene, surfel);
    write_atomic(path, |w| {
        w.write_all(header.as_bytes())?;
        let mut bytes = Vec::with_capacity(names.len() * 4);
        for i in 0..n {
            record(i, &mut values);
            bytes.clear();
            for x in &values {
                bytes.extend_from_slice(&x.to_le_bytes());
            }
            w.write_all(&bytes)?;
        }
        Ok(())
    })
}
