//! Triangle meshes read from OBJ, STL and PLY files, checked, welded and placed.
//!
//! The formats are read by well-kept crates (`tobj`, `stl_io`, `ply-rs-bw`); this module
//! only turns what they give into one indexed list of triangles, and says in words what
//! is wrong with a file that cannot be used: unreadable, empty, an index past the
//! vertices, a coordinate that is not a number, or nothing of any extent.
//!
//! Vertices at exactly the same point are welded (STL stores every triangle's corners
//! apart, and OBJ and PLY files often repeat them too), and triangles of no area are
//! dropped: the closedness test ([`Closure`]) looks at shared edges, which it can only
//! see between welded corners.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

use glam::{DMat3, DVec3};

/// Most triangles a mesh may have (a limit on what one scene may make the voxeliser read).
pub const MAX_TRIANGLES: usize = 20_000_000;
/// The largest mesh file read: room for [`MAX_TRIANGLES`] in any of the formats' text
/// forms (an OBJ takes ~70 bytes a triangle with its share of vertices).
pub const MAX_MESH_BYTES: u64 = 4 << 30;

/// Why a mesh file cannot be used: the file and the problem, in words.
#[derive(Clone, Debug, PartialEq)]
pub struct MeshError {
    pub path: PathBuf,
    pub message: String,
}

impl fmt::Display for MeshError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.message)
    }
}

impl std::error::Error for MeshError {}

/// The file formats, by extension.
pub const FORMATS: [&str; 3] = ["obj", "stl", "ply"];

/// A triangle mesh: vertices and triangles of vertex indices, counter-clockwise seen from
/// outside where the file says so (nothing here depends on it: see [`Closure`]).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TriMesh {
    pub vertices: Vec<DVec3>,
    pub triangles: Vec<[u32; 3]>,
}

/// How a mesh's triangles meet, which decides the inside test the voxeliser uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Closure {
    /// Along every edge as many triangles run one way as the other (two, on a closed
    /// manifold surface): closed and consistently oriented. Inside is where the winding
    /// number of the crossings along a ray is not zero (so overlapping closed parts, or a
    /// shell given twice, are their union).
    Oriented,
    /// Every edge has an even number of triangles, but their orientations disagree:
    /// closed, so inside is where a ray crosses the surface an odd number of times.
    Closed,
    /// Some edge has one triangle (a hole) or an odd number: inside is where the
    /// generalized winding number (Jacobson et al. 2013) is at least ½.
    Open,
}

impl Closure {
    pub fn name(self) -> &'static str {
        match self {
            Closure::Oriented => "closed and oriented: ray crossings, non-zero winding",
            Closure::Closed => "closed, orientation mixed: ray crossings, even-odd",
            Closure::Open => "open (has holes): generalized winding numbers",
        }
    }
}

impl TriMesh {
    /// Read a mesh from an OBJ, STL or PLY file (chosen by its extension).
    pub fn read(path: &Path) -> Result<TriMesh, MeshError> {
        let fail = |message: String| MeshError {
            path: path.to_path_buf(),
            message,
        };
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        if path.is_dir() {
            return Err(fail(format!(
                "is a directory, not a mesh file (an OBJ, STL or PLY file: {FORMATS:?})"
            )));
        }
        if ext.is_empty() {
            return Err(fail(format!(
                "has no extension to tell its format: allowed {FORMATS:?}"
            )));
        }
        if !FORMATS.contains(&ext.as_str()) {
            return Err(fail(format!(
                "the extension \".{ext}\" is not a mesh format: allowed {FORMATS:?}"
            )));
        }
        // A device or a pipe named like a mesh (`/dev/zero`, a FIFO) would be read without
        // end or wait for a writer: only regular files, of a size the triangle limit allows.
        if let Ok(meta) = std::fs::metadata(path) {
            if !meta.is_file() {
                return Err(fail(
                    "is not a regular file (a device, a pipe or a socket): give a mesh file".into(),
                ));
            }
            if meta.len() > MAX_MESH_BYTES {
                return Err(fail(format!(
                    "is {} bytes; a mesh file of at most {MAX_MESH_BYTES} bytes is allowed (up to {MAX_TRIANGLES} triangles)",
                    meta.len()
                )));
            }
        }
        let file = std::fs::File::open(path).map_err(|e| fail(format!("cannot be read: {e}")))?;
        let mut reader = std::io::BufReader::new(file);
        let raw = match ext.as_str() {
            "obj" => read_obj(&mut reader),
            "stl" => read_stl(&mut reader),
            _ => read_ply(&mut reader),
        }
        .map_err(|m| fail(format!("is not a valid {} file: {m}", ext.to_uppercase())))?;
        raw.checked().map_err(fail)
    }

    /// The mesh after its own checks: indices inside, coordinates finite, exact
    /// duplicates welded, triangles of no area dropped, something left of some extent.
    pub fn checked(self) -> Result<TriMesh, String> {
        if self.triangles.is_empty() {
            return Err("has no triangles (an empty mesh)".into());
        }
        if self.triangles.len() > MAX_TRIANGLES {
            return Err(format!(
                "has {} triangles; at most {MAX_TRIANGLES} are allowed",
                self.triangles.len()
            ));
        }
        if let Some((k, v)) = self
            .vertices
            .iter()
            .enumerate()
            .find(|(_, v)| !v.is_finite())
        {
            return Err(format!(
                "vertex {k} is at {:?}, which is not a finite point",
                v.to_array()
            ));
        }
        let n = self.vertices.len();
        if let Some((k, t)) = self
            .triangles
            .iter()
            .enumerate()
            .find(|(_, t)| t.iter().any(|&v| v as usize >= n))
        {
            return Err(format!(
                "triangle {k} uses vertex indices {t:?}, but the mesh has only {n} vertices"
            ));
        }
        let welded = self.welded();
        if welded.triangles.is_empty() {
            let count = match self.triangles.len() {
                1 => "its one triangle has".to_string(),
                n => format!("all {n} triangles have"),
            };
            return Err(format!(
                "{count} no area (degenerate: corners that coincide or lie on a line)"
            ));
        }
        let (lo, hi) = welded.bounds();
        let extent = hi - lo;
        if extent.min_element() <= 1e-9 * extent.max_element() {
            return Err(format!(
                "is flat or out of proportion: it spans {:?} along x, y, z (in the file's units), its least extent under 1e-9 of its largest (a flat mesh, or a vertex far from the others)",
                extent.to_array()
            ));
        }
        Ok(welded)
    }

    /// Exact duplicate vertices made one, triangles of no area dropped, unused vertices
    /// removed.
    fn welded(&self) -> TriMesh {
        let mut index: HashMap<[u64; 3], u32> = HashMap::new();
        let mut vertices = Vec::new();
        let remap: Vec<u32> = self
            .vertices
            .iter()
            .map(|v| {
                // +0.0 and -0.0 are one point.
                let key = (*v + DVec3::ZERO).to_array().map(f64::to_bits);
                *index.entry(key).or_insert_with(|| {
                    vertices.push(*v);
                    (vertices.len() - 1) as u32
                })
            })
            .collect();
        let mut used = vec![false; vertices.len()];
        let triangles: Vec<[u32; 3]> = self
            .triangles
            .iter()
            .map(|t| t.map(|v| remap[v as usize]))
            .filter(|&[a, b, c]| {
                let [pa, pb, pc] = [a, b, c].map(|v| vertices[v as usize]);
                a != b && b != c && c != a && (pb - pa).cross(pc - pa).length_squared() > 0.0
            })
            .inspect(|t| t.iter().for_each(|&v| used[v as usize] = true))
            .collect();
        let mut renumber = vec![u32::MAX; vertices.len()];
        let mut kept = Vec::new();
        for (k, v) in vertices.iter().enumerate() {
            if used[k] {
                renumber[k] = kept.len() as u32;
                kept.push(*v);
            }
        }
        TriMesh {
            vertices: kept,
            triangles: triangles
                .iter()
                .map(|t| t.map(|v| renumber[v as usize]))
                .collect(),
        }
    }

    /// A closed, outward-facing UV sphere of `rings` latitudes (poles included) and
    /// `segments` longitudes: 2·segments·(rings − 2) triangles.
    pub fn uv_sphere(centre: DVec3, radius: f64, rings: usize, segments: usize) -> TriMesh {
        let (rings, segments) = (rings.max(3), segments.max(3));
        let mut vertices = vec![centre + DVec3::Y * radius];
        for r in 1..rings - 1 {
            let theta = std::f64::consts::PI * r as f64 / (rings - 1) as f64;
            for s in 0..segments {
                let phi = std::f64::consts::TAU * s as f64 / segments as f64;
                let d = DVec3::new(
                    theta.sin() * phi.cos(),
                    theta.cos(),
                    -theta.sin() * phi.sin(),
                );
                vertices.push(centre + d * radius);
            }
        }
        vertices.push(centre - DVec3::Y * radius);
        let ring = |r: usize, s: usize| (1 + (r - 1) * segments + s % segments) as u32;
        let last = (vertices.len() - 1) as u32;
        let mut triangles = Vec::new();
        for s in 0..segments {
            triangles.push([0, ring(1, s), ring(1, s + 1)]);
            triangles.push([last, ring(rings - 2, s + 1), ring(rings - 2, s)]);
        }
        for r in 1..rings - 2 {
            for s in 0..segments {
                let (a, b, c, d) = (
                    ring(r, s),
                    ring(r, s + 1),
                    ring(r + 1, s + 1),
                    ring(r + 1, s),
                );
                triangles.push([a, d, c]);
                triangles.push([a, c, b]);
            }
        }
        TriMesh {
            vertices,
            triangles,
        }
    }

    /// The cube [0, 1]³, two triangles per face, counter-clockwise from outside.
    pub fn unit_cube() -> TriMesh {
        let vertices = (0..8)
            .map(|k| DVec3::new((k & 1) as f64, ((k >> 1) & 1) as f64, ((k >> 2) & 1) as f64))
            .collect();
        let quads = [
            [0, 2, 3, 1],
            [4, 5, 7, 6],
            [0, 1, 5, 4],
            [2, 6, 7, 3],
            [0, 4, 6, 2],
            [1, 3, 7, 5],
        ];
        let triangles = quads
            .iter()
            .flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]])
            .collect();
        TriMesh {
            vertices,
            triangles,
        }
    }

    /// The corners of the box around the vertices.
    pub fn bounds(&self) -> (DVec3, DVec3) {
        self.vertices.iter().fold(
            (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
            |(lo, hi), &v| (lo.min(v), hi.max(v)),
        )
    }

    /// Scaled by `scale`, then turned by `degrees` about x, then y, then z (fixed axes),
    /// then moved so that the box around it has its smallest corner at `corner`.
    pub fn placed(&self, scale: f64, degrees: DVec3, corner: DVec3) -> TriMesh {
        let r = rotation(degrees);
        let turned: Vec<DVec3> = self.vertices.iter().map(|&v| r * (v * scale)).collect();
        let lo = turned
            .iter()
            .fold(DVec3::splat(f64::INFINITY), |lo, &v| lo.min(v));
        TriMesh {
            vertices: turned.iter().map(|&v| v - lo + corner).collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// The size of the box around the mesh once scaled and turned ([`TriMesh::placed`]).
    pub fn placed_size(&self, scale: f64, degrees: DVec3) -> DVec3 {
        let (lo, hi) = self.placed(scale, degrees, DVec3::ZERO).bounds();
        hi - lo
    }

    /// The volume the triangles enclose (divergence theorem; negative when they face
    /// inward; meaningful for a closed mesh).
    pub fn signed_volume(&self) -> f64 {
        let c = self.bounds().0;
        self.triangles
            .iter()
            .map(|t| {
                let [a, b, d] = t.map(|v| self.vertices[v as usize] - c);
                a.dot(b.cross(d)) / 6.0
            })
            .sum()
    }

    /// How the triangles meet (see [`Closure`]).
    pub fn closure(&self) -> Closure {
        // Per undirected edge: its triangles, and the sum of their directions (+1 when a
        // triangle runs from the lower vertex to the higher).
        let mut edges: HashMap<(u32, u32), (u32, i32)> = HashMap::new();
        for t in &self.triangles {
            for e in 0..3 {
                let (a, b) = (t[e], t[(e + 1) % 3]);
                let entry = edges.entry((a.min(b), a.max(b))).or_default();
                entry.0 += 1;
                entry.1 += if a < b { 1 } else { -1 };
            }
        }
        // Balanced edges (as many triangles each way) are oriented even where more than
        // two meet: a shell given twice, or parts that share an edge, wind twice there.
        if edges.values().all(|&(_, d)| d == 0) {
            Closure::Oriented
        } else if edges.values().all(|&(n, _)| n % 2 == 0) {
            Closure::Closed
        } else {
            Closure::Open
        }
    }

    /// The number of connected parts (triangles joined through shared vertices).
    pub fn parts(&self) -> usize {
        let mut parent: Vec<u32> = (0..self.vertices.len() as u32).collect();
        fn root(parent: &mut [u32], mut v: u32) -> u32 {
            while parent[v as usize] != v {
                parent[v as usize] = parent[parent[v as usize] as usize];
                v = parent[v as usize];
            }
            v
        }
        for t in &self.triangles {
            let r0 = root(&mut parent, t[0]);
            for &v in &t[1..] {
                let r = root(&mut parent, v);
                parent[r as usize] = r0;
            }
        }
        (0..self.vertices.len() as u32)
            .filter(|&v| root(&mut parent, v) == v)
            .count()
    }
}

/// The rotation by `degrees` about x, then y, then z (fixed axes).
pub fn rotation(degrees: DVec3) -> DMat3 {
    let r = degrees * (std::f64::consts::PI / 180.0);
    DMat3::from_rotation_z(r.z) * DMat3::from_rotation_y(r.y) * DMat3::from_rotation_x(r.x)
}

/// An OBJ file with what the voxeliser does not use left out: all but its vertices and
/// faces, and the texture and normal indices in the faces (`f 1/4/2 …` becomes `f 1 …`). tobj checks
/// those indices with unchecked arithmetic (a face's `1/-3` overflowed), and only the
/// positions matter here. The lines tobj would refuse with no line named ("position
/// parse error", "face vertex index out of bounds") are checked here, where the file's
/// own line and vertex numbers are known, and faces reach tobj with their vertex
/// numbers counted from the start (a negative one counts back from the line it is on).
fn positions_only(reader: &mut impl std::io::BufRead) -> Result<Vec<u8>, String> {
    use std::io::Write;
    let mut text = Vec::new();
    let mut line = Vec::new();
    let (mut number, mut vertices) = (0usize, 0usize);
    // The face corner naming the highest vertex not yet given, checked once all are
    // known: (line, vertex number).
    let mut ahead: Option<(usize, u64)> = None;
    loop {
        line.clear();
        let n = reader
            .read_until(b'\n', &mut line)
            .map_err(|e| e.to_string())?;
        if n == 0 {
            return match ahead {
                Some((at, v)) if v > vertices as u64 => Err(format!(
                    "line {at}: a face names vertex {v}, but the file has {vertices} vertices"
                )),
                _ => Ok(text),
            };
        }
        number += 1;
        if line.first() == Some(&b'#') {
            // A comment, in whatever encoding its author's tool wrote.
            continue;
        }
        let mut words = line
            .split(u8::is_ascii_whitespace)
            .filter(|w| !w.is_empty());
        let statement = words.next();
        // Names (of objects, groups, materials) may come in any encoding; anything else
        // that is not text is not an OBJ file.
        let named = matches!(statement, Some(b"o" | b"g" | b"usemtl" | b"mtllib"));
        if !named && std::str::from_utf8(&line).is_err() {
            return Err(format!(
                "line {number} is not text (an OBJ file is; a binary mesh needs the .stl or .ply its format has)"
            ));
        }
        match statement {
            Some(b"v") => {
                vertices += 1;
                vertex_line(words, number, vertices, &line)?;
                text.extend_from_slice(&line);
            }
            Some(b"f") => {
                text.push(b'f');
                for w in words {
                    let index = w.split(|&c| c == b'/').next().unwrap_or(w);
                    let v = face_corner(index, number, vertices)?;
                    if v > vertices as u64 && ahead.is_none_or(|(_, most)| v > most) {
                        ahead = Some((number, v));
                    }
                    // Writing into a Vec cannot fail.
                    let _ = write!(text, " {v}");
                }
                text.push(b'\n');
            }
            // Texture coordinates, normals, names, groups, materials, lines: not used.
            _ => {}
        }
    }
}

/// Vertex `vertex` (the words after `v` on line `number`): three numbers, each a finite
/// f32. Checked here: past tobj, which reads f32, 1e39 is inf.
fn vertex_line<'a>(
    words: impl Iterator<Item = &'a [u8]>,
    number: usize,
    vertex: usize,
    line: &[u8],
) -> Result<(), String> {
    let shown = || String::from_utf8_lossy(line).trim().to_string();
    let coords: Vec<Option<f64>> = words
        .take(3)
        .map(|w| {
            std::str::from_utf8(w)
                .ok()
                .and_then(|w| w.parse::<f64>().ok())
        })
        .collect();
    if coords.len() < 3 || coords.iter().any(Option::is_none) {
        return Err(format!(
            "line {number}: vertex {vertex} ({:?}) is not three numbers x y z",
            shown()
        ));
    }
    if coords
        .iter()
        .flatten()
        .any(|c| c.is_nan() || c.abs() > f64::from(f32::MAX))
    {
        return Err(format!(
            "line {number}: vertex {vertex} ({:?}) is not a finite point within ±{:e}",
            shown(),
            f32::MAX
        ));
    }
    Ok(())
}

/// A face corner's vertex number (`word`, on line `number`, after `before` vertices),
/// counted from the file's first vertex (1); a negative one counts back from the line.
fn face_corner(word: &[u8], number: usize, before: usize) -> Result<u64, String> {
    let shown = String::from_utf8_lossy(word);
    let index: i64 = std::str::from_utf8(word)
        .ok()
        .and_then(|w| w.parse().ok())
        .ok_or_else(|| format!("line {number}: face corner {shown:?} is not a vertex number"))?;
    match index {
        0 => Err(format!(
            "line {number}: a face names vertex 0; vertices are numbered from 1 (or from -1 counting back)"
        )),
        i if i > 0 => Ok(i as u64),
        i if i.unsigned_abs() <= before as u64 => Ok(before as u64 + 1 - i.unsigned_abs()),
        i => Err(format!(
            "line {number}: a face names vertex {i}, counting back past the first: {before} vertices come before it"
        )),
    }
}

fn read_obj(reader: &mut impl std::io::BufRead) -> Result<TriMesh, String> {
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: false,
        ignore_points: true,
        ignore_lines: true,
    };
    let text = positions_only(reader)?;
    // Materials are not needed: a missing .mtl file is no error.
    let (models, _) = tobj::load_obj_buf(&mut text.as_slice(), &options, |_| {
        Ok((Vec::new(), Default::default()))
    })
    .map_err(|e| e.to_string())?;
    let mut mesh = TriMesh::default();
    for m in &models {
        let base = mesh.vertices.len() as u32;
        let p = &m.mesh.positions;
        mesh.vertices.extend(
            p.chunks_exact(3)
                .map(|c| DVec3::new(f64::from(c[0]), f64::from(c[1]), f64::from(c[2]))),
        );
        mesh.triangles.extend(
            m.mesh
                .indices
                .chunks_exact(3)
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
    }
    Ok(mesh)
}

/// A reader's error, saying what "failed to fill whole buffer" means: the file ended
/// before what its start said would follow.
fn ended_early(e: &std::io::Error) -> String {
    match e.kind() {
        std::io::ErrorKind::UnexpectedEof => format!(
            "the file ends before what its start says follows: cut short, or not a mesh file ({e})"
        ),
        _ => e.to_string(),
    }
}

/// The first line of an ASCII STL file (`text`) that is not what its first word says
/// it is (`facet normal x y z`, `vertex x y z`), or that ends a loop of other than three
/// vertices.
fn ascii_stl_fault(text: &[u8]) -> Option<String> {
    let mut corners = 0;
    for (k, line) in text.split(|&c| c == b'\n').enumerate() {
        let line = String::from_utf8_lossy(line);
        let mut words = line.split_ascii_whitespace();
        let (expected, numbers) = match words.next() {
            Some("vertex") => {
                corners += 1;
                ("vertex x y z", words)
            }
            Some("facet") if words.next() == Some("normal") => ("facet normal x y z", words),
            Some("outer") => {
                corners = 0;
                continue;
            }
            Some("endloop") if corners != 3 => {
                return Some(format!(
                    "line {}: a loop ends after {corners} vertices; a facet has 3",
                    k + 1
                ));
            }
            _ => continue,
        };
        let numbers: Vec<&str> = numbers.collect();
        if numbers.len() != 3 || numbers.iter().any(|w| w.parse::<f32>().is_err()) {
            return Some(format!(
                "line {}: {:?} is not {expected}, three numbers",
                k + 1,
                line.trim()
            ));
        }
    }
    None
}

fn read_stl(reader: &mut (impl std::io::Read + std::io::Seek)) -> Result<TriMesh, String> {
    use std::io::SeekFrom;
    let stl = match stl_io::read_stl(reader) {
        Ok(stl) => stl,
        Err(e) => {
            // The ASCII reader's words name no line ("invalid float literal"): find it.
            let mut text = Vec::new();
            let ascii = reader.seek(SeekFrom::Start(0)).is_ok()
                && reader.read_to_end(&mut text).is_ok()
                && text.starts_with(b"solid");
            return Err(match ascii.then(|| ascii_stl_fault(&text)).flatten() {
                Some(fault) => fault,
                None => ended_early(&e),
            });
        }
    };
    // A binary STL says in its header how many 50-byte triangles follow; the reader
    // trusts it, so a file holding more (or fewer) than it says would lose them unseen.
    let bytes = reader.seek(SeekFrom::End(0)).map_err(|e| e.to_string())?;
    let mut head = [0u8; 84];
    reader.seek(SeekFrom::Start(0)).map_err(|e| e.to_string())?;
    if bytes >= 84 && reader.read_exact(&mut head).is_ok() {
        let said = u32::from_le_bytes([head[80], head[81], head[82], head[83]]) as u64;
        let binary = said == stl.faces.len() as u64;
        if binary && bytes != 84 + 50 * said {
            return Err(format!(
                "a binary STL whose header says {said} triangles ({} bytes) but which holds {bytes} bytes: damaged or cut short",
                84 + 50 * said
            ));
        }
    }
    Ok(TriMesh {
        vertices: stl
            .vertices
            .iter()
            .map(|v| DVec3::new(f64::from(v[0]), f64::from(v[1]), f64::from(v[2])))
            .collect(),
        triangles: stl
            .faces
            .iter()
            .map(|f| f.vertices.map(|v| v as u32))
            .collect(),
    })
}

fn read_ply(reader: &mut impl std::io::Read) -> Result<TriMesh, String> {
    use ply_rs_bw::ply::Property;
    let parser = ply_rs_bw::parser::Parser::<ply_rs_bw::ply::DefaultElement>::new();
    let mut bytes = Vec::new();
    reader.read_to_end(&mut bytes).map_err(|e| e.to_string())?;
    let ply = parser.read_ply(&mut bytes.as_slice()).map_err(|e| {
        // The reader's words on one line (it puts a cause on a second, indented).
        let words = e
            .to_string()
            .split_whitespace()
            .collect::<Vec<_>>()
            .join(" ");
        // They name the file's line; say which element it is, and what it should hold.
        let line = words
            .strip_prefix("Line ")
            .and_then(|rest| rest.split(':').next())
            .and_then(|n| n.parse().ok());
        line.and_then(|n| ply_line_fault(&bytes, n, &words))
            .unwrap_or(words)
    })?;
    let number = |p: &Property| -> Option<f64> {
        Some(match *p {
            Property::Char(v) => f64::from(v),
            Property::UChar(v) => f64::from(v),
            Property::Short(v) => f64::from(v),
            Property::UShort(v) => f64::from(v),
            Property::Int(v) => f64::from(v),
            Property::UInt(v) => f64::from(v),
            Property::Float(v) => f64::from(v),
            Property::Double(v) => v,
            _ => return None,
        })
    };
    let list = |p: &Property| -> Option<Vec<i64>> {
        Some(match p {
            Property::ListChar(v) => v.iter().map(|&x| i64::from(x)).collect(),
            Property::ListUChar(v) => v.iter().map(|&x| i64::from(x)).collect(),
            Property::ListShort(v) => v.iter().map(|&x| i64::from(x)).collect(),
            Property::ListUShort(v) => v.iter().map(|&x| i64::from(x)).collect(),
            Property::ListInt(v) => v.iter().map(|&x| i64::from(x)).collect(),
            Property::ListUInt(v) => v.iter().map(|&x| i64::from(x)).collect(),
            _ => return None,
        })
    };
    let vertices = ply
        .payload
        .get("vertex")
        .ok_or("it has no \"vertex\" element")?;
    let mut mesh = TriMesh::default();
    for (k, v) in vertices.iter().enumerate() {
        let coord = |name: &str| {
            v.get(name)
                .and_then(number)
                .ok_or(format!("vertex {k} has no number \"{name}\""))
        };
        mesh.vertices
            .push(DVec3::new(coord("x")?, coord("y")?, coord("z")?));
    }
    let faces = ply
        .payload
        .get("face")
        .ok_or("it has no \"face\" element")?;
    for (k, f) in faces.iter().enumerate() {
        let corners = f
            .get("vertex_indices")
            .or_else(|| f.get("vertex_index"))
            .and_then(list)
            .ok_or(format!("face {k} has no list \"vertex_indices\""))?;
        if corners.len() < 3 {
            return Err(format!(
                "face {k} has {} corners; a face needs 3 or more",
                corners.len()
            ));
        }
        let index = |v: i64| {
            u32::try_from(v).map_err(|_| {
                format!("face {k} uses vertex index {v}, which is negative or too large")
            })
        };
        // A polygon as a fan about its first corner.
        let first = index(corners[0])?;
        for w in corners[1..].windows(2) {
            mesh.triangles.push([first, index(w[0])?, index(w[1])?]);
        }
    }
    Ok(mesh)
}

/// What is wrong with line `number` (from 1) of the PLY file `bytes`, as its header
/// tells, where the reader's `words` name only the line: a header line of none of the
/// header's forms, or (ASCII) which element a data line is (counted from 0, as the faces
/// count vertices) and what that element holds. None if the header does not place the
/// line, or the reader said something else (its words then stand).
fn ply_line_fault(bytes: &[u8], number: usize, words: &str) -> Option<String> {
    let text = String::from_utf8_lossy(bytes);
    let lines: Vec<&str> = text.lines().collect();
    let end = lines.iter().position(|l| l.trim() == "end_header");
    let line = lines.get(number.checked_sub(1)?)?.trim();
    if end.is_none_or(|end| number <= end) {
        // A line of a known form that the reader refused for another reason (a property
        // before any element, a count too large) has the reader's own words.
        if !words.contains("Couldn't parse line") {
            return None;
        }
        return Some(format!(
            "line {number} (\"{line}\") is not a PLY header line: allowed \"ply\", \"format ascii 1.0\" (or binary_little_endian, binary_big_endian), \"comment TEXT\", \"obj_info TEXT\", \"element NAME COUNT\", \"property TYPE NAME\", \"property list COUNT_TYPE TYPE NAME\", \"end_header\"; a TYPE is char, uchar, short, ushort, int, uint, float or double (or int8, uint8, int16, uint16, int32, uint32, float32, float64)"
        ));
    }
    let end = end?;
    if !words.contains("Couldn't read element line") {
        return None;
    }
    // (name, count, properties) of each element, in the header's order.
    let mut elements: Vec<(&str, usize, Vec<String>)> = Vec::new();
    for line in &lines[..end] {
        let fields: Vec<&str> = line.split_whitespace().collect();
        match fields.as_slice() {
            // A binary file's data has no lines.
            ["format", format, ..] if *format != "ascii" => return None,
            ["element", name, count] => elements.push((name, count.parse().ok()?, Vec::new())),
            ["property", "list", _, item, name] => elements
                .last_mut()?
                .2
                .push(format!("a list of {item} {name}")),
            ["property", kind, name] => elements.last_mut()?.2.push(format!("{kind} {name}")),
            _ => {}
        }
    }
    let mut first = end + 2;
    for (name, count, properties) in &elements {
        // A header's count is the file's word: no sum of them may overflow.
        if (first..first.saturating_add(*count)).contains(&number) {
            return Some(format!(
                "line {number}: {name} {} of {count}, counting from 0 (\"{line}\"), is not what the header says a {name} holds: {}",
                number - first,
                properties.join(", ")
            ));
        }
        first = first.saturating_add(*count);
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_cube_is_closed_and_has_its_volume() {
        let c = TriMesh::unit_cube()
            .checked()
            .expect("a cube is a valid mesh");
        assert_eq!(c.closure(), Closure::Oriented);
        assert!((c.signed_volume() - 1.0).abs() < 1e-12);
        assert_eq!(c.parts(), 1);
        let mut open = c.clone();
        open.triangles.pop();
        assert_eq!(open.closure(), Closure::Open);
        let mut flipped = c.clone();
        flipped.triangles[0].swap(1, 2);
        assert_eq!(flipped.closure(), Closure::Closed);
    }

    #[test]
    fn an_obj_gives_its_positions_whatever_else_its_faces_index() {
        let text = b"v 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0 0\nvn 0 0 1\nf 1/1/1 2//1 3/-3\nf 1/99999999999999999999 2 3\n";
        let mesh = read_obj(&mut text.as_slice()).expect("texture and normal indices are ignored");
        assert_eq!(mesh.vertices.len(), 3);
        assert_eq!(mesh.triangles, vec![[0, 1, 2], [0, 1, 2]]);
    }

    #[test]
    fn an_obj_as_tools_write_it_reads_as_its_triangles() {
        // A Latin-1 comment and names, groups and materials, a line element, negative
        // vertex numbers, a face before the vertices it names, and a quad.
        let text = b"# Cr\xe9\xe9 par un outil\nf 1 2 3\no t\xeate\nmtllib a.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 1 1 0\ng dessus\nusemtl m\ns 1\nf -4/1 -2/2 -1/3 -3/4\nl 1 2\n";
        let mesh = read_obj(&mut text.as_slice()).expect("read");
        assert_eq!(mesh.vertices.len(), 4);
        assert_eq!(mesh.triangles.len(), 3, "{:?}", mesh.triangles);
        let corners: Vec<DVec3> = mesh
            .triangles
            .iter()
            .flat_map(|t| t.map(|v| mesh.vertices[v as usize]))
            .collect();
        assert_eq!(corners[..3], [DVec3::ZERO, DVec3::X, DVec3::Y]);
        assert_eq!(
            corners[3..6],
            [DVec3::ZERO, DVec3::Y, DVec3::ONE.with_z(0.0)]
        );
    }

    #[test]
    fn a_face_past_the_vertices_is_named_after_one_naming_a_later_vertex() {
        let text = b"f 1 2 3\nf 1 2 9\nv 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\n";
        let e = read_obj(&mut text.as_slice()).expect_err("vertex 9 is not there");
        assert!(
            e.contains("line 2: a face names vertex 9, but the file has 4 vertices"),
            "{e}"
        );
    }

    #[test]
    fn a_uv_sphere_is_closed_outward_and_round() {
        let s = TriMesh::uv_sphere(DVec3::ONE, 2.0, 40, 60);
        assert_eq!(s.triangles.len(), 2 * 60 * 38);
        assert_eq!(s.closure(), Closure::Oriented);
        let ball = 4.0 / 3.0 * std::f64::consts::PI * 8.0;
        let v = s.signed_volume();
        assert!(v > 0.98 * ball && v < ball, "{v} against {ball}");
    }

    #[test]
    fn placing_scales_turns_and_moves_the_box() {
        let c = TriMesh::unit_cube();
        let p = c.placed(2.0, DVec3::new(0.0, 0.0, 90.0), DVec3::new(1.0, 2.0, 3.0));
        let (lo, hi) = p.bounds();
        assert!((lo - DVec3::new(1.0, 2.0, 3.0)).length() < 1e-12);
        assert!((hi - DVec3::new(3.0, 4.0, 5.0)).length() < 1e-12);
        assert!((p.signed_volume() - 8.0).abs() < 1e-9);
    }

    #[test]
    fn bad_meshes_say_what_is_wrong() {
        let empty = TriMesh::default()
            .checked()
            .expect_err("a bad mesh is refused");
        assert!(empty.contains("no triangles"), "{empty}");
        let mut c = TriMesh::unit_cube();
        c.triangles[3] = [0, 1, 99];
        let e = c.checked().expect_err("a bad mesh is refused");
        assert!(e.contains("triangle 3") && e.contains("99"), "{e}");
        let mut c = TriMesh::unit_cube();
        c.vertices[2].x = f64::NAN;
        let e = c.checked().expect_err("a bad mesh is refused");
        assert!(e.contains("vertex 2") && e.contains("finite"), "{e}");
        let line = TriMesh {
            vertices: vec![DVec3::ZERO, DVec3::X, DVec3::X * 2.0],
            triangles: vec![[0, 1, 2]],
        };
        let e = line.checked().expect_err("a bad mesh is refused");
        assert!(e.contains("no area"), "{e}");
        let flat = TriMesh {
            vertices: vec![DVec3::ZERO, DVec3::X, DVec3::Y],
            triangles: vec![[0, 1, 2]],
        };
        let e = flat.checked().expect_err("a bad mesh is refused");
        assert!(e.contains("flat"), "{e}");
    }

    #[test]
    fn duplicate_corners_are_welded() {
        let c = TriMesh::unit_cube();
        // Every triangle with corners of its own, as STL stores them.
        let apart = TriMesh {
            vertices: c
                .triangles
                .iter()
                .flat_map(|t| t.map(|v| c.vertices[v as usize]))
                .collect(),
            triangles: (0..c.triangles.len() as u32)
                .map(|k| [3 * k, 3 * k + 1, 3 * k + 2])
                .collect(),
        };
        let w = apart.checked().expect("valid");
        assert_eq!(w.vertices.len(), 8);
        assert_eq!(w.closure(), Closure::Oriented);
    }
}
