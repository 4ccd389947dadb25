//! Each piece's surface out to other tools: VTK PolyData (`.vtp`, and a `.pvd` series for
//! ParaView), Wavefront OBJ, PLY and binary glTF 2.0 (`.glb`, for Blender and game
//! engines). The surface is `sectio_core::surface`'s: outer faces and cut faces through
//! where the blade went, closed per piece.
//!
//! # Decisions
//!
//! - **Well-kept crates for the formats where there are some**: `ply-rs-bw` writes the
//!   PLY (binary little-endian), `gltf` the glTF's JSON and its GLB container. The
//!   PolyData goes through the frames' own VTK writer (`output.rs`: binary appended, zlib
//!   blocks, as ParaView writes it): the one VTK crate the registry serves, `vtkio` 0.6,
//!   pulls in nom 3 and quick-xml 0.22, which today's compiler already flags as code a
//!   future Rust will reject. OBJ is a few lines of text written here: the crate the
//!   registry serves for writing it (`obj-exporter` 0.2) has not changed since 2017.
//! - **One point where faces meet, in the formats read for their shape**: the surface
//!   keeps a vertex per smoothing group where groups meet (a box's edges and corners, a
//!   cut's rim on the outside), so that normals stay crisp there; written so to VTP, PLY
//!   or OBJ, those coincident copies leave every such seam open to the reader (VTK's
//!   connectivity found one region per side of a box, its feature edges the seams as
//!   boundary edges). VTP, PLY and OBJ therefore hold each point once and are closed as
//!   written, each piece one region. OBJ still gives each corner its group's normal
//!   (`f v//vn`); VTP and PLY have one normal per point, the mean of its groups' normals
//!   there (ParaView's *Generate Surface Normals* with a feature angle splits the seams
//!   again for shading). glTF keeps a vertex per group, as the format expects (one normal
//!   per vertex; Blender's importer merges them on request).
//! - **What each format carries**: positions and vertex normals (smooth within the
//!   surface's smoothing groups, so crisp at corners and where a cut meets the outside);
//!   per triangle its piece and whether it is a cut face: VTP cell arrays `piece` and
//!   `cut_face`, PLY face properties of the same names, OBJ one object per piece
//!   (`o piece_N`) with the cut faces in group `cut_face`, glTF one mesh and node per
//!   piece with two primitives: the outside in the piece's colour and the cut faces in
//!   the material's inside colour (the viewer's).

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::io::Write;

use crate::output::write_whole;
use std::path::Path;

use glam::Vec3;
use sectio_core::Vec3s;
use sectio_core::sim::Simulation;
use sectio_core::surface::{SurfaceBuilder, SurfaceMesh};

/// The file formats a surface goes out in.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MeshFormat {
    Vtp,
    Obj,
    Ply,
    Gltf,
}

impl MeshFormat {
    pub const NAMES: [&'static str; 4] = ["vtp", "obj", "ply", "gltf"];

    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "vtp" => Some(Self::Vtp),
            "obj" => Some(Self::Obj),
            "ply" => Some(Self::Ply),
            "gltf" | "glb" => Some(Self::Gltf),
            _ => None,
        }
    }

    /// The format a file name's extension names, if any.
    pub fn of_path(path: &Path) -> Option<Self> {
        path.extension()
            .and_then(|e| e.to_str())
            .and_then(|e| Self::from_name(&e.to_ascii_lowercase()))
    }

    /// The format `name` gives, else the one `path`'s extension names; the errors name
    /// the argument as the caller calls it (`format_arg`, `path_arg`: `--format` and
    /// `--out` on the command line).
    pub fn choose(
        name: Option<&str>,
        path: &Path,
        format_arg: &str,
        path_arg: &str,
    ) -> Result<Self, String> {
        match (name, Self::of_path(path)) {
            (Some(name), _) => Self::from_name(name).ok_or_else(|| {
                format!(
                    "{format_arg} {name}: not a surface format; allowed {:?}",
                    Self::NAMES
                )
            }),
            (None, Some(f)) => Ok(f),
            (None, None) => Err(format!(
                "{path_arg} {}: give {format_arg} ({:?}) or a file name ending in one of them",
                path.display(),
                Self::NAMES
            )),
        }
    }

    pub fn extension(self) -> &'static str {
        match self {
            Self::Vtp => "vtp",
            Self::Obj => "obj",
            Self::Ply => "ply",
            Self::Gltf => "glb",
        }
    }
}

/// Whether `path` names glTF's text form (`.gltf`) rather than the binary `.glb`.
fn is_gltf_text(path: &Path) -> bool {
    path.extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("gltf"))
}

/// The inside of the material where a cut shows it, linear RGB (`INSIDE` in scene.wgsl,
/// with a quarter of the piece's colour there).
pub const INSIDE: [f32; 3] = [0.86, 0.42, 0.36];

/// A surface at one moment: positions, normals, triangles and each triangle's piece and
/// whether it is a cut face.
pub struct SurfaceFrame {
    pub positions: Vec<Vec3>,
    pub normals: Vec<Vec3>,
    /// Per vertex: the point of the surface it is, numbered from 0 (vertices of one point
    /// in different smoothing groups share it).
    pub point: Vec<u32>,
    pub triangles: Vec<[u32; 3]>,
    pub piece: Vec<u32>,
    pub cut: Vec<bool>,
}

/// A surface's points, each once: what VTP and PLY write.
pub struct SharedPoints {
    pub positions: Vec<Vec3>,
    /// The mean of the normals of the point's vertices (one per smoothing group there).
    pub normals: Vec<Vec3>,
    /// The frame's triangles over the points.
    pub triangles: Vec<[u32; 3]>,
}

impl SurfaceFrame {
    /// `mesh` at the particle positions `pos`, with the particles' pieces `pieces`.
    /// Only the vertices the triangles use are kept (a surface remade after cuts keeps
    /// slots for vertices it no longer uses).
    pub fn of(mesh: &SurfaceMesh, pos: &Vec3s, pieces: &[u32]) -> Self {
        let positions = mesh.positions(pos);
        let normals = mesh.normals(&positions);
        let mut index = vec![u32::MAX; positions.len()];
        let mut kept = Vec::new();
        let triangles: Vec<[u32; 3]> = mesh
            .triangles
            .iter()
            .map(|t| {
                t.map(|v| {
                    if index[v as usize] == u32::MAX {
                        index[v as usize] = kept.len() as u32;
                        kept.push(v as usize);
                    }
                    index[v as usize]
                })
            })
            .collect();
        let mut point_of_weld = HashMap::new();
        let point = kept
            .iter()
            .map(|&v| {
                let next = point_of_weld.len() as u32;
                *point_of_weld.entry(mesh.weld[v]).or_insert(next)
            })
            .collect();
        SurfaceFrame {
            point,
            piece: (0..mesh.triangles.len())
                .map(|t| pieces[mesh.particle[mesh.triangles[t][0] as usize] as usize])
                .collect(),
            cut: (0..mesh.triangles.len()).map(|t| mesh.is_cut(t)).collect(),
            triangles,
            positions: kept.iter().map(|&v| positions[v]).collect(),
            normals: kept.iter().map(|&v| normals[v]).collect(),
        }
    }

    /// A simulation's surface now (`surfaces` keeps the cells it made, so that a series
    /// remakes only the cells that changed).
    pub fn of_simulation(sim: &Simulation, surfaces: &mut SurfaceBuilder) -> Self {
        surfaces.update(&sim.lattice, &sim.state.alive, sim.crossings());
        Self::of(surfaces.mesh(), &sim.state.pos, &sim.state.piece)
    }

    /// The number of distinct points (see [`SurfaceFrame::point`]).
    pub fn point_count(&self) -> usize {
        self.point.iter().max().map_or(0, |&p| p as usize + 1)
    }

    /// The surface with each point once, its normal the mean of its vertices' normals.
    pub fn shared_points(&self) -> SharedPoints {
        let n = self.point_count();
        let mut positions = vec![Vec3::ZERO; n];
        let mut normals = vec![Vec3::ZERO; n];
        for (v, &p) in self.point.iter().enumerate() {
            positions[p as usize] = self.positions[v];
            normals[p as usize] += self.normals[v];
        }
        SharedPoints {
            positions,
            // Groups meeting with opposite normals (a sheet one cell thin) sum to nothing:
            // any unit vector serves, as for the surface's own normals.
            normals: normals
                .iter()
                .map(|n| n.try_normalize().unwrap_or(Vec3::Y))
                .collect(),
            triangles: self.point_triangles(),
        }
    }

    /// The triangles over the points rather than the vertices.
    fn point_triangles(&self) -> Vec<[u32; 3]> {
        self.triangles
            .iter()
            .map(|t| t.map(|v| self.point[v as usize]))
            .collect()
    }

    /// The pieces, in order, each with its triangles.
    fn by_piece(&self) -> BTreeMap<u32, Vec<usize>> {
        let mut out: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
        for (t, &p) in self.piece.iter().enumerate() {
            out.entry(p).or_default().push(t);
        }
        out
    }

    pub fn write(&self, path: &Path, format: MeshFormat) -> Result<(), String> {
        let fail = |e: String| format!("{}: {e}", path.display());
        match format {
            MeshFormat::Vtp => {
                crate::output::write_vtp(path, self).map_err(|e| fail(e.to_string()))
            }
            MeshFormat::Obj => self.write_obj(path).map_err(|e| fail(e.to_string())),
            MeshFormat::Ply => self.write_ply(path).map_err(fail),
            // glTF has no empty buffer: a body one particle thick has no cells, hence no
            // surface.
            MeshFormat::Gltf if self.triangles.is_empty() => Err(fail(
                "the surface is empty (a body one particle thick along an axis has no cells): nothing to write as glTF".into(),
            )),
            // `.gltf` is glTF's text form (JSON, the buffer inside it as a data URI, as
            // readers expect of that extension); any other name gets the binary `.glb`.
            MeshFormat::Gltf if is_gltf_text(path) => self.write_gltf_text(path).map_err(fail),
            MeshFormat::Gltf => self.write_glb(path).map_err(fail),
        }
    }

    fn write_gltf_text(&self, path: &Path) -> Result<(), String> {
        use base64::Engine;
        let (mut root, bin) = self.gltf();
        let data = base64::engine::general_purpose::STANDARD.encode(&bin);
        root.buffers[0].uri = Some(format!("data:application/octet-stream;base64,{data}"));
        let json = root.to_vec_pretty().map_err(|e| e.to_string())?;
        write_whole(path, |f| f.write_all(&json)).map_err(|e| e.to_string())
    }

    fn write_obj(&self, path: &Path) -> std::io::Result<()> {
        write_whole(path, |f| {
            writeln!(
                f,
                "# sectio surface: one object per piece, cut faces in group cut_face"
            )?;
            // Positions once per point, normals once per vertex (its group's).
            for p in &self.shared_points().positions {
                writeln!(f, "v {} {} {}", p.x, p.y, p.z)?;
            }
            for n in &self.normals {
                writeln!(f, "vn {} {} {}", n.x, n.y, n.z)?;
            }
            for (piece, tris) in self.by_piece() {
                writeln!(f, "o piece_{piece}")?;
                for cut in [false, true] {
                    writeln!(f, "g {}", if cut { "cut_face" } else { "outside" })?;
                    for &t in tris.iter().filter(|&&t| self.cut[t] == cut) {
                        let corners =
                            self.triangles[t].map(|v| (self.point[v as usize] + 1, v + 1));
                        let [(a, na), (b, nb), (c, nc)] = corners;
                        writeln!(f, "f {a}//{na} {b}//{nb} {c}//{nc}")?;
                    }
                }
            }
            Ok(())
        })
    }

    fn write_ply(&self, path: &Path) -> Result<(), String> {
        use ply_rs_bw::ply::{
            Addable, DefaultElement, ElementDef, Encoding, Ply, Property, PropertyDef,
            PropertyType, ScalarType,
        };
        let mut ply = Ply::<DefaultElement>::new();
        ply.header.encoding = Encoding::BinaryLittleEndian;
        ply.header
            .comments
            .push("sectio surface: per face its piece and whether it is a cut face".into());
        let float = PropertyType::Scalar(ScalarType::Float);
        let mut vertex = ElementDef::new("vertex".into());
        for name in ["x", "y", "z", "nx", "ny", "nz"] {
            vertex
                .properties
                .add(PropertyDef::new(name.into(), float.clone()));
        }
        ply.header.elements.add(vertex);
        let mut face = ElementDef::new("face".into());
        face.properties.add(PropertyDef::new(
            "vertex_indices".into(),
            PropertyType::List(ScalarType::UChar, ScalarType::Int),
        ));
        face.properties.add(PropertyDef::new(
            "piece".into(),
            PropertyType::Scalar(ScalarType::UInt),
        ));
        face.properties.add(PropertyDef::new(
            "cut_face".into(),
            PropertyType::Scalar(ScalarType::UChar),
        ));
        ply.header.elements.add(face);
        let points = self.shared_points();
        let vertices = (0..points.positions.len())
            .map(|v| {
                let mut e = DefaultElement::new();
                let (p, n) = (points.positions[v], points.normals[v]);
                for (name, value) in ["x", "y", "z", "nx", "ny", "nz"]
                    .iter()
                    .zip([p.x, p.y, p.z, n.x, n.y, n.z])
                {
                    e.insert((*name).into(), Property::Float(value));
                }
                e
            })
            .collect();
        ply.payload.insert("vertex".into(), vertices);
        let faces = (0..self.triangles.len())
            .map(|t| {
                let mut e = DefaultElement::new();
                let idx = points.triangles[t].map(|v| v as i32).to_vec();
                e.insert("vertex_indices".into(), Property::ListInt(idx));
                e.insert("piece".into(), Property::UInt(self.piece[t]));
                e.insert("cut_face".into(), Property::UChar(u8::from(self.cut[t])));
                e
            })
            .collect();
        ply.payload.insert("face".into(), faces);
        write_whole(path, |f| {
            ply_rs_bw::writer::Writer::new()
                .write_ply(f, &mut ply)
                .map(|_| ())
        })
        .map_err(|e| e.to_string())
    }

    fn write_glb(&self, path: &Path) -> Result<(), String> {
        let (root, bin) = self.gltf();
        let json = root.to_vec().map_err(|e| e.to_string())?;
        let length = (12 + 8 + json.len().next_multiple_of(4) + 8 + bin.len()) as u32;
        let glb = gltf::binary::Glb {
            header: gltf::binary::Header {
                magic: *b"glTF",
                version: 2,
                length,
            },
            json: Cow::Owned(json),
            bin: Some(Cow::Owned(bin)),
        };
        write_whole(path, |f| glb.to_writer(f).map_err(std::io::Error::other))
            .map_err(|e| e.to_string())
    }

    /// The glTF document and its binary buffer: one mesh and node per piece, each piece's
    /// own vertices, its outside and its cut faces as two primitives.
    fn gltf(&self) -> (gltf::json::Root, Vec<u8>) {
        use gltf::json::validation::Checked::Valid;
        use gltf::json::validation::USize64;
        use gltf::json::{self, accessor, buffer, mesh};
        let mut root = json::Root::default();
        let mut bin: Vec<u8> = Vec::new();
        let mut views: Vec<(usize, usize, Option<buffer::Target>)> = Vec::new();
        let mut push_view = |bytes: Vec<u8>, target: buffer::Target| {
            let at = bin.len();
            bin.extend(bytes);
            while !bin.len().is_multiple_of(4) {
                bin.push(0);
            }
            views.push((at, bin.len() - at, Some(target)));
            views.len() - 1
        };
        struct Pending {
            view: usize,
            count: usize,
            kind: accessor::Type,
            component: accessor::ComponentType,
            bounds: Option<([f32; 3], [f32; 3])>,
        }
        let mut accessors: Vec<Pending> = Vec::new();
        let cut_material = {
            let [r, g, b] = INSIDE;
            material(&mut root, "cut face (inside)", [r, g, b])
        };
        let mut meshes = Vec::new();
        for (piece, tris) in self.by_piece() {
            // The piece's own vertices, renumbered.
            let mut local: BTreeMap<u32, u32> = BTreeMap::new();
            for &t in &tris {
                for v in self.triangles[t] {
                    let next = local.len() as u32;
                    local.entry(v).or_insert(next);
                }
            }
            let mut order = vec![0u32; local.len()];
            for (&v, &k) in &local {
                order[k as usize] = v;
            }
            let pos: Vec<Vec3> = order.iter().map(|&v| self.positions[v as usize]).collect();
            let lo = pos.iter().fold(Vec3::splat(f32::MAX), |a, &b| a.min(b));
            let hi = pos.iter().fold(Vec3::splat(f32::MIN), |a, &b| a.max(b));
            let f32_bytes = |v: &[Vec3]| -> Vec<u8> {
                v.iter()
                    .flat_map(|p| p.to_array())
                    .flat_map(f32::to_le_bytes)
                    .collect()
            };
            let pos_view = push_view(f32_bytes(&pos), buffer::Target::ArrayBuffer);
            let normals: Vec<Vec3> = order.iter().map(|&v| self.normals[v as usize]).collect();
            let nrm_view = push_view(f32_bytes(&normals), buffer::Target::ArrayBuffer);
            let vec3 = |view, bounds| Pending {
                view,
                count: order.len(),
                kind: accessor::Type::Vec3,
                component: accessor::ComponentType::F32,
                bounds,
            };
            accessors.push(vec3(pos_view, Some((lo.to_array(), hi.to_array()))));
            let pos_acc = accessors.len() - 1;
            accessors.push(vec3(nrm_view, None));
            let nrm_acc = accessors.len() - 1;
            let colour = sectio_render::geometry::piece_colour(piece);
            let outside = material(&mut root, &format!("piece {piece}"), colour);
            let mut primitives = Vec::new();
            for (cut, mat) in [(false, outside), (true, cut_material)] {
                let idx: Vec<u32> = tris
                    .iter()
                    .filter(|&&t| self.cut[t] == cut)
                    .flat_map(|&t| self.triangles[t].map(|v| local[&v]))
                    .collect();
                if idx.is_empty() {
                    continue;
                }
                let view = push_view(
                    idx.iter().flat_map(|i| i.to_le_bytes()).collect(),
                    buffer::Target::ElementArrayBuffer,
                );
                accessors.push(Pending {
                    view,
                    count: idx.len(),
                    kind: accessor::Type::Scalar,
                    component: accessor::ComponentType::U32,
                    bounds: None,
                });
                primitives.push((accessors.len() - 1, mat));
            }
            meshes.push((piece, pos_acc, nrm_acc, primitives));
        }
        let buf = root.push(json::Buffer {
            byte_length: USize64::from(bin.len()),
            extensions: Default::default(),
            extras: Default::default(),
            name: None,
            uri: None,
        });
        let views: Vec<json::Index<buffer::View>> = views
            .into_iter()
            .map(|(at, len, target)| {
                root.push(buffer::View {
                    buffer: buf,
                    byte_length: USize64::from(len),
                    byte_offset: Some(USize64::from(at)),
                    byte_stride: None,
                    extensions: Default::default(),
                    extras: Default::default(),
                    name: None,
                    target: target.map(Valid),
                })
            })
            .collect();
        let accessors: Vec<json::Index<json::Accessor>> = accessors
            .into_iter()
            .map(|a| {
                root.push(json::Accessor {
                    buffer_view: Some(views[a.view]),
                    byte_offset: Some(USize64(0)),
                    count: USize64::from(a.count),
                    component_type: Valid(accessor::GenericComponentType(a.component)),
                    extensions: Default::default(),
                    extras: Default::default(),
                    type_: Valid(a.kind),
                    min: a.bounds.map(|b| json::Value::from(b.0.to_vec())),
                    max: a.bounds.map(|b| json::Value::from(b.1.to_vec())),
                    name: None,
                    normalized: false,
                    sparse: None,
                })
            })
            .collect();
        let mut nodes = Vec::new();
        for (piece, pos, nrm, primitives) in meshes {
            let primitives = primitives
                .into_iter()
                .map(|(indices, mat)| mesh::Primitive {
                    attributes: BTreeMap::from([
                        (Valid(mesh::Semantic::Positions), accessors[pos]),
                        (Valid(mesh::Semantic::Normals), accessors[nrm]),
                    ]),
                    extensions: Default::default(),
                    extras: Default::default(),
                    indices: Some(accessors[indices]),
                    material: Some(mat),
                    mode: Valid(mesh::Mode::Triangles),
                    targets: None,
                })
                .collect();
            let m = root.push(json::Mesh {
                extensions: Default::default(),
                extras: Default::default(),
                name: Some(format!("piece {piece}")),
                primitives,
                weights: None,
            });
            nodes.push(root.push(json::Node {
                mesh: Some(m),
                name: Some(format!("piece {piece}")),
                ..Default::default()
            }));
        }
        let scene = root.push(json::Scene {
            extensions: Default::default(),
            extras: Default::default(),
            name: Some("sectio".into()),
            nodes,
        });
        root.scene = Some(scene);
        (root, bin)
    }
}

/// A plain, slightly rough, two-sided material of one colour (linear RGB).
fn material(
    root: &mut gltf::json::Root,
    name: &str,
    [r, g, b]: [f32; 3],
) -> gltf::json::Index<gltf::json::Material> {
    use gltf::json::material::{PbrBaseColorFactor, PbrMetallicRoughness, StrengthFactor};
    root.push(gltf::json::Material {
        name: Some(name.into()),
        double_sided: true,
        pbr_metallic_roughness: PbrMetallicRoughness {
            base_color_factor: PbrBaseColorFactor([r, g, b, 1.0]),
            metallic_factor: StrengthFactor(0.0),
            roughness_factor: StrengthFactor(0.7),
            ..Default::default()
        },
        ..Default::default()
    })
}

/// Where `sectio run --surface-every` writes the surface of step `step`, relative to the
/// output folder (`surfaces.pvd` lists them).
pub fn surface_file(step: u64) -> std::path::PathBuf {
    std::path::PathBuf::from("surfaces").join(format!("{step:06}.vtp"))
}
