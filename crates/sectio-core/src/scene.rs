//! Scene files (TOML): object, material, world, solver, blades, scripted actions, output.
//!
//! Parsing happens in two passes: serde reads the text into plain `Raw*` structs that
//! reject unknown keys and wrong types (toml reports the line and column), then
//! `Scene::from_raw` checks every value against its allowed range and builds the
//! lattice, the parameters and the blades. A value error names the field, the value and
//! what is allowed, and points at the line and column where the field is written.
//! Nothing here panics on any input.

use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use glam::{DVec3, Vec3};
use serde::Deserialize;
use toml::de::DeValue;

use crate::blade::{Blade, BladeError};
use crate::contact::Contacts;
use crate::cut::CutAlgorithm;
use crate::engine::Backend;
use crate::lattice::{Lattice, MAX_BODIES};
use crate::obstacle::BladeContact;
use crate::params::{
    DEFAULT_DAMPING_RATIO, DEFAULT_POISSON_RATIO, Integrator, Material, MaterialPreset, Params,
    Room, Solver, SpringParams, World,
};
use crate::ranges::{self, FieldRange};
use crate::shape::mesh::{Closure, TriMesh};
use crate::shape::{Shape, samples, voxel};

/// Most triangle evaluations the generalized winding numbers of an open mesh may take
/// (about a minute on two cores).
const MAX_WINDING_WORK: u64 = 4_000_000_000;
use crate::sim::{Action, ActionKind, MAX_MOVES_PER_STEP, NamedBlade, Pace, Simulation};
use crate::state::{State, flags};

mod spans;
use spans::Doc;

/// The longest scene file read \[bytes\].
pub const MAX_SCENE_BYTES: u64 = 4 << 20;

/// The most particles a scene may ask for (about 4 GB of state).
pub const MAX_PARTICLES: usize = 64 << 20;

/// A scene file error, with where it is.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{}:{line}:{column}: {field}: {message}", file.display())]
pub struct SceneError {
    pub file: PathBuf,
    pub line: usize,
    pub column: usize,
    /// Dotted path of the field, e.g. `object.step` or `blades[1].width`.
    pub field: String,
    pub message: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawScene {
    object: Option<RawObject>,
    objects: Option<Vec<RawObject>>,
    #[serde(default)]
    material: RawMaterial,
    #[serde(default)]
    world: RawWorld,
    #[serde(default)]
    solver: RawSolver,
    #[serde(default)]
    blades: Vec<RawBlade>,
    #[serde(default)]
    actions: Vec<RawAction>,
    #[serde(default)]
    output: RawOutput,
    #[serde(default)]
    contacts: RawContacts,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawContacts {
    enabled: Option<bool>,
    radius: Option<RawDt>,
    compliance: Option<f64>,
    damping: Option<f64>,
    friction: Option<f64>,
    iterations: Option<i64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawObject {
    name: Option<String>,
    /// A box: its size [m]; or a shape: a mesh file, its scale and turn.
    #[serde(default, deserialize_with = "three_opt")]
    size: Option<[f64; 3]>,
    mesh: Option<String>,
    scale: Option<f64>,
    #[serde(default, deserialize_with = "three_opt")]
    rotation: Option<[f64; 3]>,
    step: f64,
    #[serde(default, deserialize_with = "three_opt")]
    origin: Option<[f64; 3]>,
    density: Option<f64>,
    mass: Option<f64>,
    #[serde(default)]
    pin: Vec<RawPin>,
    /// The object's own material (default: the scene's `[material]`).
    material: Option<RawMaterial>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawPin {
    face: Option<String>,
    #[serde(default, deserialize_with = "three_opt")]
    min: Option<[f64; 3]>,
    #[serde(default, deserialize_with = "three_opt")]
    max: Option<[f64; 3]>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMaterial {
    preset: Option<String>,
    youngs_modulus: Option<f64>,
    poisson_ratio: Option<f64>,
    damping_ratio: Option<f64>,
    structural: Option<RawSpring>,
    shear: Option<RawSpring>,
    bend: Option<RawSpring>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSpring {
    stiffness: Option<f64>,
    damping: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawWorld {
    #[serde(default, deserialize_with = "three_opt")]
    gravity: Option<[f64; 3]>,
    #[serde(default, deserialize_with = "three_opt")]
    wind: Option<[f64; 3]>,
    drag: Option<f64>,
    room: Option<RawRoom>,
    restitution: Option<f64>,
    friction: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRoom {
    #[serde(deserialize_with = "three")]
    min: [f64; 3],
    #[serde(deserialize_with = "three")]
    max: [f64; 3],
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawSolver {
    integrator: Option<String>,
    dt: Option<RawDt>,
    substeps: Option<i64>,
    iterations: Option<i64>,
    cut: Option<String>,
    threads: Option<i64>,
    backend: Option<String>,
}

/// `[x, y, z]`: exactly three numbers. (serde's fixed arrays read the first three items
/// of a longer TOML array and ignore the rest, so `[1, 2, 3, "x"]` passed unnoticed.)
fn three<'de, D: serde::Deserializer<'de>>(d: D) -> Result<[f64; 3], D::Error> {
    let v = Vec::<f64>::deserialize(d)?;
    <[f64; 3]>::try_from(v.as_slice())
        .map_err(|_| serde::de::Error::invalid_length(v.len(), &"an array of length 3"))
}

fn three_opt<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Option<[f64; 3]>, D::Error> {
    three(d).map(Some)
}

/// `solver.dt` and `contacts.radius`: a number, or a word (only "auto" is one).
#[derive(Debug)]
enum RawDt {
    Seconds(f64),
    Word(String),
}

impl<'de> Deserialize<'de> for RawDt {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = RawDt;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a number or \"auto\"")
            }
            fn visit_f64<E>(self, v: f64) -> Result<RawDt, E> {
                Ok(RawDt::Seconds(v))
            }
            fn visit_i64<E>(self, v: i64) -> Result<RawDt, E> {
                Ok(RawDt::Seconds(v as f64))
            }
            fn visit_u64<E>(self, v: u64) -> Result<RawDt, E> {
                Ok(RawDt::Seconds(v as f64))
            }
            fn visit_str<E>(self, v: &str) -> Result<RawDt, E> {
                Ok(RawDt::Word(v.to_string()))
            }
        }
        d.deserialize_any(Visitor)
    }
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawBlade {
    name: String,
    preset: Option<String>,
    #[serde(default, deserialize_with = "three_opt")]
    a: Option<[f64; 3]>,
    #[serde(default, deserialize_with = "three_opt")]
    b: Option<[f64; 3]>,
    #[serde(default, deserialize_with = "three_opt")]
    d: Option<[f64; 3]>,
    width: Option<f64>,
    step: Option<f64>,
    obstacle: Option<bool>,
    friction: Option<f64>,
    compliance: Option<f64>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawAction {
    at: f64,
    blade: String,
    cut: Option<f64>,
    retract: Option<f64>,
    #[serde(default, deserialize_with = "three_opt")]
    a: Option<[f64; 3]>,
    #[serde(default, deserialize_with = "three_opt")]
    b: Option<[f64; 3]>,
    #[serde(default, deserialize_with = "three_opt")]
    d: Option<[f64; 3]>,
    #[serde(default, deserialize_with = "three_opt")]
    aim: Option<[f64; 3]>,
    step: Option<f64>,
    every: Option<i64>,
    speed: Option<f64>,
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
struct RawOutput {
    duration: Option<f64>,
    steps: Option<i64>,
    frames_every: Option<i64>,
}

/// What a headless run of the scene does unless the command line says otherwise.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OutputSettings {
    pub duration: Option<f64>,
    pub steps: Option<u64>,
    pub frames_every: Option<u64>,
}

/// A loaded, validated scene.
#[derive(Clone, Debug)]
pub struct Scene {
    pub name: String,
    pub lattice: Lattice,
    pub params: Params,
    pub pinned: Vec<usize>,
    pub blades: Vec<NamedBlade>,
    pub actions: Vec<Action>,
    pub cut_algorithm: CutAlgorithm,
    pub threads: Option<usize>,
    /// Where it runs (`solver.backend`; default auto).
    pub backend: Backend,
    pub output: OutputSettings,
    /// Name of the first object's material preset, if one was used.
    pub preset: Option<String>,
    /// The objects, one per body of the lattice, in its order.
    pub objects: Vec<SceneObject>,
}

/// What a scene says about one of its objects beyond its box (`Lattice::bodies`).
#[derive(Clone, Debug, PartialEq)]
pub struct SceneObject {
    /// `name`, or "object k".
    pub name: String,
    /// Its material preset, if one was used.
    pub preset: Option<String>,
    /// ρ [kg/m³].
    pub density: f64,
    /// The mesh file of a shape (as the scene names it), None for a box.
    pub mesh: Option<String>,
}

/// The box of one object, read and checked, and its shape if it has one.
struct ObjectBox {
    dims: [usize; 3],
    step: f64,
    origin: Vec3,
    shape: Option<Arc<Shape>>,
}

/// A mesh object's mesh: read, scaled and turned (its box's corner still at 0).
struct PlacedMesh {
    mesh: TriMesh,
    closure: Closure,
    dims: [usize; 3],
}

/// Read `{field}.mesh` (relative to the scene file's folder), `.scale` and `.rotation`,
/// and the grid the mesh needs at spacing `step`.
fn object_mesh(
    o: &RawObject,
    path: &str,
    field: &str,
    ctx: &Ctx<'_>,
    step: f64,
) -> Result<PlacedMesh, SceneError> {
    let key = |k: &str| format!("{field}.{k}");
    let scale = o.scale.map_or(Ok(1.0), |v| {
        ctx.within(&key("scale"), v, &ranges::OBJECT_SCALE)
    })?;
    let mut degrees = [0.0; 3];
    for (a, &v) in o.rotation.unwrap_or_default().iter().enumerate() {
        degrees[a] = ctx.within(&key("rotation"), v, &ranges::OBJECT_ROTATION)?;
    }
    if path.trim().is_empty() {
        return Err(ctx.err(
            &key("mesh"),
            "the path is empty: give a mesh file (OBJ, STL or PLY), relative to the scene file",
        ));
    }
    let file = Path::new(path);
    let file = ctx.base.join(file);
    let mesh = TriMesh::read(&file).map_err(|e| ctx.err(&key("mesh"), e.to_string()))?;
    let mesh = mesh.placed(scale, DVec3::from_array(degrees), DVec3::ZERO);
    let (lo, hi) = mesh.bounds();
    let extent = hi - lo;
    if !extent.is_finite() {
        return Err(ctx.err(
            &key("scale"),
            format!(
                "{path}: its vertices, scaled by {} = {} and turned, reach {:?} to {:?} m, past what a number can hold: use a smaller scale",
                key("scale"),
                ranges::show(scale),
                lo.to_array(),
                hi.to_array()
            ),
        ));
    }
    if extent.max_element() / step > MAX_PARTICLES as f64 {
        return Err(ctx.err(
            &key("step"),
            format!(
                "the mesh spans {:?} m, {} spacings at {} = {} m: more than the {MAX_PARTICLES} particles allowed",
                extent.to_array(),
                ranges::show(extent.max_element() / step),
                key("step"),
                ranges::show(step)
            ),
        ));
    }
    let (corner, dims) = Shape::grid_of(lo, hi, step);
    let grid = dims
        .iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .filter(|&n| n <= MAX_PARTICLES);
    if grid.is_none() {
        return Err(ctx.err(
            &key("step"),
            format!(
                "the mesh's box at a spacing of {} = {} m is a grid of {} × {} × {} particles; at most {MAX_PARTICLES} are allowed: use a larger spacing or a smaller scale",
                key("step"),
                ranges::show(step),
                dims[0],
                dims[1],
                dims[2]
            ),
        ));
    }
    // What voxelising will take: the columns' lists of triangles, and for a mesh with
    // holes a winding number per triangle for each stretch of each row cast.
    let entries = voxel::column_entries(&mesh, corner, step, dims);
    if entries > voxel::MAX_COLUMN_ENTRIES {
        return Err(ctx.err(
            &key("mesh"),
            format!(
                "its triangles cover {entries} columns of cells in all at a spacing of {} m (at most {} are allowed): the mesh has many long triangles; use a larger spacing or split them",
                ranges::show(step),
                voxel::MAX_COLUMN_ENTRIES
            ),
        ));
    }
    let closure = mesh.closure();
    if closure == Closure::Open {
        // Per row cast, a winding number per triangle for each stretch between its
        // crossings: at most one more than the triangles in its column.
        let per_cell = 1 + (samples(closure) * samples(closure)) as u64;
        let rows = (dims[0] * dims[1]) as u64 * per_cell;
        let work = (rows + per_cell * entries).saturating_mul(mesh.triangles.len() as u64);
        if work > MAX_WINDING_WORK {
            return Err(ctx.err(
                &key("mesh"),
                format!(
                    "is open (it has holes), so its inside takes winding numbers: about {work:.2e} triangle evaluations at a spacing of {} m, more than the {MAX_WINDING_WORK:.0e} allowed; close its holes, use fewer triangles or a larger spacing",
                    ranges::show(step)
                ),
            ));
        }
    }
    Ok(PlacedMesh {
        mesh,
        closure,
        dims,
    })
}

/// The particles along each axis of a box of `size` at spacing `step`.
fn box_dims(
    size: &[f64; 3],
    field: &str,
    ctx: &Ctx<'_>,
    step: f64,
) -> Result<[usize; 3], SceneError> {
    let key = |k: &str| format!("{field}.{k}");
    let mut dims = [0usize; 3];
    for (axis, (&len, label)) in size.iter().zip(["L (x)", "h (y)", "l (z)"]).enumerate() {
        let len = ctx.within(&key("size"), len, &ranges::OBJECT_SIZE)?;
        let cells = len / step;
        if cells > MAX_PARTICLES as f64 {
            return Err(ctx.err(
                &key("size"),
                format!(
                    "{label} = {} m at a spacing of {} = {} m is {} spacings: the lattice would have more than the {MAX_PARTICLES} particles allowed",
                    ranges::show(len),
                    key("step"),
                    ranges::show(step),
                    ranges::show(cells)
                ),
            ));
        }
        let whole = cells.round();
        if (cells - whole).abs() > 1e-6 * cells.max(1.0) {
            let (below, above) = (cells.floor() * step, cells.ceil() * step);
            return Err(ctx.err(
                &key("size"),
                format!(
                    "{label} = {len} is not a whole multiple of the spacing p = {} = {step}: nearest valid sizes are {below} and {above}",
                    key("step")
                ),
            ));
        }
        dims[axis] = whole as usize + 1;
    }
    Ok(dims)
}

/// Read `{field}.size`, `.step` and `.origin` (required when the scene has `several`
/// objects; one object stands on the floor in the middle of the room by default).
fn object_box(
    o: &RawObject,
    field: &str,
    ctx: &Ctx<'_>,
    world: &World,
    several: bool,
) -> Result<ObjectBox, SceneError> {
    let key = |k: &str| format!("{field}.{k}");
    let step = ctx.within(&key("step"), o.step, &ranges::OBJECT_STEP)?;
    let (dims, mesh) = match (&o.size, &o.mesh) {
        (Some(size), None) => {
            for (k, given) in [
                ("scale", o.scale.is_some()),
                ("rotation", o.rotation.is_some()),
            ] {
                if given {
                    return Err(ctx.err(
                        &key(k),
                        format!("{} belongs to a mesh object (`mesh = \"FILE\"`); a box is placed by its size and origin", key(k)),
                    ));
                }
            }
            (box_dims(size, field, ctx, step)?, None)
        }
        (None, Some(path)) => {
            let placed = object_mesh(o, path, field, ctx, step)?;
            (placed.dims, Some((placed.mesh, placed.closure)))
        }
        (Some(_), Some(_)) => {
            return Err(ctx.err(
                &key("mesh"),
                format!("give either {field}.size (a box) or {field}.mesh (a shape from a mesh file), not both"),
            ));
        }
        (None, None) => {
            return Err(ctx.err(
                &key("size"),
                format!("{field} needs size = [L, h, l] (a box) or mesh = \"FILE\" (an OBJ, STL or PLY mesh)"),
            ));
        }
    };
    dims.iter()
        .try_fold(1usize, |n, &d| n.checked_mul(d))
        .filter(|&n| n <= MAX_PARTICLES)
        .ok_or_else(|| {
            ctx.err(
                &key("size"),
                format!(
                    "the lattice would have {} × {} × {} particles ({field}.size / {field}.step + 1 per axis); at most {MAX_PARTICLES} are allowed",
                    dims[0], dims[1], dims[2]
                ),
            )
        })?;
    let size = Vec3::new(
        (dims[0] - 1) as f32,
        (dims[1] - 1) as f32,
        (dims[2] - 1) as f32,
    ) * step as f32;
    let origin = match o.origin {
        Some(v) => ctx.vec3(&key("origin"), v)?,
        None if several => {
            return Err(ctx.err(
                field,
                format!("{field}.origin is required when a scene has several objects (the corner of the box, or of the box around the mesh, with the smallest x, y, z) [m]"),
            ));
        }
        None => {
            let c = (world.room.min + world.room.max) * 0.5;
            Vec3::new(c.x - size.x * 0.5, world.room.min.y, c.z - size.z * 0.5)
        }
    };
    // f32 must still tell neighbouring particles apart where the object is.
    let far = (origin.abs() + size.abs()).max_element();
    let resolution = far * f32::EPSILON;
    if resolution > 1e-3 * step as f32 {
        return Err(ctx.err(
            &key("origin"),
            format!(
                "the object reaches {far:.3e} m from the room's origin, where 32-bit floats resolve only {resolution:.2e} m, more than a thousandth of the spacing p = {} m: move it nearer to 0 or use a larger spacing",
                ranges::show(step)
            ),
        ));
    }
    let (lo, hi) = (origin, origin + size);
    // Within f32 rounding of the room counts as inside (the walls hold it there).
    let slack =
        Vec3::splat(1e-6 * (world.room.min.abs().max(world.room.max.abs()).max_element() + 1.0));
    let inside =
        |p: Vec3| p.cmpge(world.room.min - slack).all() && p.cmple(world.room.max + slack).all();
    if !(inside(lo) && inside(hi)) {
        return Err(ctx.err(
            &key("origin"),
            format!(
                "the object spans {:?} to {:?}, which is not inside the room {:?} to {:?}",
                lo.to_array(),
                hi.to_array(),
                world.room.min.to_array(),
                world.room.max.to_array()
            ),
        ));
    }
    let shape = match mesh {
        None => None,
        Some((mesh, closure)) => {
            let placed = mesh.placed(1.0, DVec3::ZERO, origin.as_dvec3());
            // Thinner than a cell along an axis, the lattice cannot hold its shape: the
            // cells it touches would weigh many times its volume. (Measured before the
            // move to `origin`, which would round a tiny mesh's extent away.)
            let (lo, hi) = mesh.bounds();
            let extent = hi - lo;
            if extent.min_element() < step {
                return Err(ctx.err(
                    &key("mesh"),
                    format!(
                        "the mesh spans {:?} m along x, y, z, thinner than one spacing {} = {} m along an axis, so the lattice cannot hold its shape: use a smaller spacing or a larger scale",
                        extent.to_array().map(|v| v as f32),
                        key("step"),
                        ranges::show(step)
                    ),
                ));
            }
            let shape = Shape::of_mesh_in(&placed, closure, origin.as_dvec3(), step, dims);
            if shape.particles() == 0 {
                return Err(ctx.err(
                    &key("mesh"),
                    format!(
                        "no cell of the grid at a spacing of {} = {} m holds any of the mesh: use a smaller spacing or a larger scale",
                        key("step"),
                        ranges::show(step)
                    ),
                ));
            }
            Some(Arc::new(shape))
        }
    };
    Ok(ObjectBox {
        dims,
        step,
        origin,
        shape,
    })
}

/// Builds errors that point into the text.
struct Ctx<'a> {
    file: &'a Path,
    /// The folder relative mesh paths start from.
    base: &'a Path,
    doc: &'a Doc<'a>,
}

impl Ctx<'_> {
    fn err(&self, field: &str, message: impl Into<String>) -> SceneError {
        let (line, column) = self.doc.position_of(field);
        SceneError {
            file: self.file.to_path_buf(),
            line,
            column,
            field: field.to_string(),
            message: message.into(),
        }
    }

    fn finite(&self, field: &str, v: f64) -> Result<f64, SceneError> {
        if v.is_finite() {
            Ok(v)
        } else {
            Err(self.err(field, format!("value {v} is not a finite number")))
        }
    }

    fn vec3(&self, field: &str, v: [f64; 3]) -> Result<Vec3, SceneError> {
        for c in v {
            if !c.is_finite() {
                return Err(self.err(field, format!("value {v:?} has a non-finite component")));
            }
            if let Err(m) = ranges::fits_f32(c) {
                return Err(self.err(field, format!("component {m}")));
            }
        }
        Ok(Vec3::new(v[0] as f32, v[1] as f32, v[2] as f32))
    }

    /// A number inside `range` (`field` names where it is written: a range's key may be a
    /// template such as `material.[kind].stiffness`).
    fn within(&self, field: &str, v: f64, range: &FieldRange) -> Result<f64, SceneError> {
        range.check(v).map_err(|m| self.err(field, m))
    }

    /// An optional number inside `range` as f32, or `default` when the field is absent.
    fn within_or(
        &self,
        field: &str,
        v: Option<f64>,
        default: f32,
        range: &FieldRange,
    ) -> Result<f32, SceneError> {
        v.map_or(Ok(default), |v| {
            self.within(field, v, range).map(|v| v as f32)
        })
    }

    /// A whole number inside `range`.
    fn int_within(&self, field: &str, v: i64, range: &FieldRange) -> Result<i64, SceneError> {
        range.check_int(v).map_err(|m| self.err(field, m))
    }

    /// An optional whole number inside `range`.
    fn int_within_opt(
        &self,
        field: &str,
        v: Option<i64>,
        range: &FieldRange,
    ) -> Result<Option<i64>, SceneError> {
        v.map(|v| self.int_within(field, v, range)).transpose()
    }

    fn vec3_or(&self, field: &str, v: Option<[f64; 3]>, default: Vec3) -> Result<Vec3, SceneError> {
        v.map_or(Ok(default), |v| self.vec3(field, v))
    }
}

impl Scene {
    /// Load and validate a scene file (at most [`MAX_SCENE_BYTES`], UTF-8).
    pub fn load(path: &Path) -> Result<Scene, SceneError> {
        let text = read_text(path)?;
        let name = path
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        Scene::parse(&text, path, &name)
    }
}

/// A scene's text: at most [`MAX_SCENE_BYTES`], UTF-8 (an error names the first byte that
/// is not, by line and column).
pub fn read_text(path: &Path) -> Result<String, SceneError> {
    let file_error = |line, column, message: String| SceneError {
        file: path.to_path_buf(),
        line,
        column,
        field: "file".into(),
        message,
    };
    let mut bytes = Vec::new();
    std::fs::File::open(path)
        .and_then(|f| f.take(MAX_SCENE_BYTES + 1).read_to_end(&mut bytes))
        .map_err(|e| file_error(0, 0, format!("cannot read the file: {e}")))?;
    if bytes.len() as u64 > MAX_SCENE_BYTES {
        return Err(file_error(
            1,
            1,
            format!(
                "the file is larger than {} KiB: a scene is a short text file",
                MAX_SCENE_BYTES >> 10
            ),
        ));
    }
    let text = String::from_utf8(bytes).map_err(|e| {
        let valid = e.utf8_error().valid_up_to();
        let ok = std::str::from_utf8(&e.as_bytes()[..valid]).unwrap_or_default();
        let (line, column) = Doc::parse(ok).line_col(valid);
        file_error(
            line,
            column,
            format!(
                "byte 0x{:02x} at offset {valid} is not UTF-8: a scene is UTF-8 text",
                e.as_bytes()[valid]
            ),
        )
    })?;
    Ok(text)
}

impl Scene {
    /// The scene's actions with every stroke paced in steps ([`Pace::Steps`]) paced
    /// instead by the speed those steps give at this scene's dt and the blade's Δs at
    /// that time: the same blade speed in simulated time under another step (another
    /// integrator, another spacing's automatic dt).
    pub fn actions_at_speed(&self) -> Vec<Action> {
        self.actions
            .iter()
            .zip(self.action_speeds())
            .map(|(a, v)| Action {
                pace: Pace::Speed(v),
                ..*a
            })
            .collect()
    }

    /// The blade speed of each action's stroke [m/s] at this scene's dt and the blade's
    /// Δs at that time (as the actions before it left it).
    pub fn action_speeds(&self) -> Vec<f32> {
        let dt = self.params.solver.dt;
        self.actions
            .iter()
            .zip(ds_at_each_action(&self.blades, &self.actions))
            .map(|(a, ds)| a.pace.speed(ds, dt))
            .collect()
    }

    /// Parse and validate scene text; `file` labels errors, and mesh files are found
    /// relative to its folder.
    pub fn parse(text: &str, file: &Path, name: &str) -> Result<Scene, SceneError> {
        let base = file.parent().unwrap_or(Path::new(""));
        Scene::parse_from(text, file, name, base)
    }

    /// [`Scene::parse`] with mesh files found relative to `base` (a scene made from
    /// text of no file of its own: a label in `file`).
    pub fn parse_from(
        text: &str,
        file: &Path,
        name: &str,
        base: &Path,
    ) -> Result<Scene, SceneError> {
        let doc = Doc::parse(text);
        let error = |span: Option<std::ops::Range<usize>>, field: String, message: String| {
            let (line, column) = span.map_or((1, 1), |s| doc.line_col(s.start));
            SceneError {
                file: file.to_path_buf(),
                line,
                column,
                field,
                message,
            }
        };
        if let Some(e) = &doc.error {
            let span = e.span();
            let at = span.clone().map_or(0, |s| s.start);
            let path = doc.path_at(at);
            let message = e.message().trim().to_string();
            // toml says "duplicate key" without the key: it is the text at the span.
            let written = span
                .clone()
                .and_then(|s| text.get(s))
                .unwrap_or_default()
                .trim();
            let (field, message) = if message == "duplicate key" && !written.is_empty() {
                let table = doc.table_before(at);
                let key = written.trim_matches('"');
                let field = if table.is_empty() {
                    key.to_string()
                } else {
                    format!("{table}.{key}")
                };
                (
                    field,
                    format!("duplicate key `{key}`: each key may be set once in a table"),
                )
            } else if path.is_empty() {
                ("syntax".to_string(), format!("not valid TOML: {message}"))
            } else {
                (path, format!("not valid TOML: {message}"))
            };
            return Err(error(span, field, message));
        }
        let raw: RawScene = toml::from_str(text).map_err(|e| {
            let span = e.span();
            let path = doc.path_at(span.clone().map_or(0, |s| s.start));
            let (field, message) = serde_error(&doc, path, e.message());
            error(span, field, message)
        })?;
        let ctx = Ctx {
            file,
            base,
            doc: &doc,
        };
        Scene::from_raw(raw, &ctx, name)
    }

    fn from_raw(raw: RawScene, ctx: &Ctx<'_>, name: &str) -> Result<Scene, SceneError> {
        let world = world(&raw.world, ctx)?;
        let (list, table): (Vec<&RawObject>, &str) = match (&raw.object, &raw.objects) {
            (Some(o), None) => (vec![o], "object"),
            (None, Some(list)) if !list.is_empty() => (list.iter().collect(), "objects"),
            (Some(_), Some(_)) => {
                return Err(ctx.err(
                    "objects",
                    "give one [object] table or several [[objects]] tables, not both",
                ));
            }
            _ => {
                return Err(ctx.err(
                    "object",
                    "a scene needs an [object] table (one box) or [[objects]] tables (several)",
                ));
            }
        };
        if list.len() > MAX_BODIES {
            return Err(ctx.err(
                &format!("objects[{MAX_BODIES}]"),
                format!(
                    "a scene holds at most {MAX_BODIES} objects; this one has {}",
                    list.len()
                ),
            ));
        }
        let several = list.len() > 1;
        let field = |k: usize| {
            if table == "object" {
                "object".to_string()
            } else {
                format!("objects[{k}]")
            }
        };
        let mut boxes = Vec::with_capacity(list.len());
        for (k, o) in list.iter().enumerate() {
            boxes.push(object_box(o, &field(k), ctx, &world, several)?);
        }
        let mut lattice = Lattice::of_bodies(
            &boxes
                .iter()
                .map(|b| (b.dims, b.step as f32, b.origin))
                .collect::<Vec<_>>(),
        );
        for (k, b) in boxes.iter().enumerate() {
            if let Some(shape) = &b.shape {
                lattice.set_shape(k, shape.clone());
            }
        }
        let present = lattice.present();
        if present > MAX_PARTICLES || lattice.len() > MAX_PARTICLES {
            return Err(ctx.err(
                &field(0),
                format!(
                    "the objects have {present} particles in a grid of {} × {} × {} = {} (each object in its own x-slabs, padded to the largest in y and z); at most {MAX_PARTICLES} are allowed",
                    lattice.dims[0],
                    lattice.dims[1],
                    lattice.dims[2],
                    lattice.len()
                ),
            ));
        }
        let mut objects = Vec::with_capacity(list.len());
        let mut first = None;
        for (k, (o, b)) in list.iter().zip(&boxes).enumerate() {
            let f = field(k);
            let body = &lattice.bodies()[k];
            let density = match (o.density, o.mass) {
                (Some(_), Some(_)) => {
                    return Err(ctx.err(
                        &format!("{f}.mass"),
                        format!("give either {f}.mass (total) or {f}.density, not both"),
                    ));
                }
                (None, Some(m)) => {
                    ctx.within(&format!("{f}.mass"), m, &ranges::OBJECT_MASS)? / body.volume()
                }
                (d, None) => ctx.within(
                    &format!("{f}.density"),
                    d.unwrap_or(1000.0),
                    &ranges::OBJECT_DENSITY,
                )?,
            };
            // Each particle weighs its share of the cells (`state.rs`), so the body weighs
            // ρ·V: the interior mass ρ·p³ follows from the density or from mass / V.
            let particle_mass = density * b.step.powi(3);
            // The smallest particle (a corner) weighs an eighth of an interior one.
            let smallest = particle_mass / 8.0;
            let mass_field = if o.mass.is_some() {
                format!("{f}.mass")
            } else {
                format!("{f}.density")
            };
            ranges::fits_f32(particle_mass)
                .and_then(|()| ranges::fits_f32(smallest))
                .map_err(|m| {
                    ctx.err(
                        &mass_field,
                        format!(
                            "gives the particles masses whose {m}; choose a value that does not"
                        ),
                    )
                })?;
            let particle_mass = particle_mass as f32;
            let (raw_material, prefix) = match &o.material {
                Some(m) => (m, format!("{f}.material")),
                None => (&raw.material, "material".to_string()),
            };
            let (material, preset) =
                material(raw_material, ctx, &prefix, b.step as f32, particle_mass)?;
            for kind in crate::lattice::SpringKind::ALL {
                let sp = material.of_kind(kind);
                if !(sp.stiffness.is_finite() && sp.damping.is_finite()) {
                    return Err(ctx.err(
                        &prefix,
                        format!(
                            "the {} springs come out as k = {} N/m, c = {} N·s/m, beyond 32-bit floats: lower the modulus, the damping or the mass",
                            kind.name(),
                            sp.stiffness,
                            sp.damping
                        ),
                    ));
                }
            }
            if k == 0 {
                first = Some((material, particle_mass, preset.clone()));
            } else {
                lattice.set_own_material(k, material, particle_mass);
            }
            let name = o.name.clone().unwrap_or_else(|| format!("object {k}"));
            if objects.iter().any(|other: &SceneObject| other.name == name) {
                return Err(ctx.err(
                    &format!("{}.name", field(k)),
                    format!(
                        "another object is already named \"{name}\": allowed a name of its own"
                    ),
                ));
            }
            objects.push(SceneObject {
                name,
                preset,
                density,
                mesh: o.mesh.clone(),
            });
        }
        let (material, particle_mass, preset) = first.expect("at least one object");
        let solver = solver(&raw.solver, ctx)?;
        let cut_algorithm = match &raw.solver.cut {
            None => CutAlgorithm::default(),
            Some(s) => CutAlgorithm::from_name(s).ok_or_else(|| {
                ctx.err(
                    "solver.cut",
                    format!(
                        "value \"{s}\" is not a cut algorithm: allowed {:?}",
                        CutAlgorithm::NAMES
                    ),
                )
            })?,
        };
        let backend = match &raw.solver.backend {
            None => Backend::default(),
            Some(s) => Backend::from_name(s).ok_or_else(|| {
                ctx.err(
                    "solver.backend",
                    format!(
                        "value \"{s}\" is not a backend: allowed {:?}",
                        Backend::NAMES
                    ),
                )
            })?,
        };
        let threads = match raw.solver.threads {
            None | Some(0) => None,
            Some(t) => Some(ctx.int_within("solver.threads", t, &ranges::SOLVER_THREADS)? as usize),
        };
        let contacts = contacts(&raw.contacts, ctx, &lattice)?;
        if contacts.enabled {
            objects_apart(&lattice, ctx, &field, contacts.distance(&lattice))?;
        }
        let mut params = Params {
            material,
            interior_mass: particle_mass,
            world,
            solver,
            contacts,
        };
        params.follow_auto_dt(&lattice);
        auto_dt_usable(&params, &lattice, ctx)?;
        let mut pinned = Vec::new();
        for (k, o) in list.iter().enumerate() {
            pinned.extend(pins(&o.pin, ctx, &field(k), &lattice, k)?);
        }
        let mut blades = blades(&raw.blades, ctx, &lattice)?;
        implicit_preset_blades(&raw.actions, ctx, &lattice, &mut blades)?;
        let actions = actions(&raw.actions, ctx, &blades, params.solver.dt)?;
        let out = &raw.output;
        if out.duration.is_some() && out.steps.is_some() {
            return Err(ctx.err(
                "output.steps",
                "output.duration and output.steps both given: allowed one of them (a run's length in seconds or in steps)",
            ));
        }
        let output = OutputSettings {
            duration: out
                .duration
                .map(|d| ctx.within("output.duration", d, &ranges::OUTPUT_DURATION))
                .transpose()?,
            steps: ctx
                .int_within_opt("output.steps", out.steps, &ranges::OUTPUT_STEPS)?
                .map(|v| v as u64),
            frames_every: ctx
                .int_within_opt(
                    "output.frames_every",
                    out.frames_every,
                    &ranges::OUTPUT_FRAMES_EVERY,
                )?
                .map(|v| v as u64),
        };
        if let Some(d) = output.duration
            && d / f64::from(params.solver.dt) < 0.5
        {
            return Err(ctx.err(
                "output.duration",
                format!(
                    "value {} s is shorter than one step (solver.dt = {} s): allowed at least that",
                    ranges::show(d),
                    params.solver.dt
                ),
            ));
        }
        Ok(Scene {
            name: name.to_string(),
            lattice,
            params,
            pinned,
            blades,
            actions,
            cut_algorithm,
            threads,
            backend,
            output,
            preset,
            objects,
        })
    }

    /// The initial state: the lattice at rest with the scene's pins.
    pub fn initial_state(&self) -> State {
        let masses: Vec<f32> = (0..self.lattice.bodies().len())
            .map(|k| self.lattice.body_params(k, &self.params).interior_mass)
            .collect();
        let mut s = State::of_bodies(&self.lattice, &masses);
        for &i in &self.pinned {
            s.flags[i] |= flags::PINNED;
        }
        s
    }

    /// A simulation of this scene (`threads` overrides the scene's).
    pub fn simulation(
        &self,
        threads: Option<usize>,
    ) -> Result<Simulation, rayon::ThreadPoolBuildError> {
        Simulation::new(
            self.lattice.clone(),
            self.params,
            self.initial_state(),
            self.blades.clone(),
            self.actions.clone(),
            self.cut_algorithm,
            threads.or(self.threads),
        )
    }
}

/// The field and message of a type or shape error serde reports at the field `path`.
fn serde_error(doc: &Doc<'_>, path: String, message: &str) -> (String, String) {
    let message = message.trim();
    let expected = message
        .split_once("expected ")
        .map_or("another type", |(_, e)| e);
    let expected = match expected {
        "f64" => "a number",
        "i64" => "a whole number",
        "a sequence" => "an array",
        e if e.starts_with("struct Raw") => "a table",
        e => e,
    }
    .to_string();
    let quoted = message.split('`').nth(1);
    if let Some(name) = quoted.filter(|_| message.starts_with("missing field")) {
        let field = if path.is_empty() {
            name.to_string()
        } else {
            format!("{path}.{name}")
        };
        return (
            field,
            format!("missing field `{name}`: this table needs it"),
        );
    }
    if message.starts_with("unknown field") {
        let key = quoted.unwrap_or_default();
        let shown = if key.is_empty() {
            "`\"\"` (an empty key)".to_string()
        } else {
            format!("`{key}`")
        };
        let field = if path.is_empty() {
            "scene".to_string()
        } else {
            path
        };
        return (field, format!("unknown field {shown}: expected {expected}"));
    }
    let field = if path.is_empty() {
        "scene".to_string()
    } else {
        path
    };
    let written = doc.value_of(&field);
    if let Some(DeValue::Datetime(dt)) = written {
        return (
            field,
            format!("value {dt} is a date-time, which no scene field takes: expected {expected}"),
        );
    }
    // serde's names for the types, in the scene's words.
    let found = message
        .split_once(", expected")
        .map_or(message, |(found, _)| found)
        .replace("$__toml_private_datetime", "a date-time");
    (field, format!("{found}, expected {expected}"))
}

fn world(w: &RawWorld, ctx: &Ctx<'_>) -> Result<World, SceneError> {
    let d = World::default();
    let room = match &w.room {
        None => d.room,
        Some(r) => {
            let (min, max) = (
                ctx.vec3("world.room.min", r.min)?,
                ctx.vec3("world.room.max", r.max)?,
            );
            if !min.cmplt(max).all() {
                return Err(ctx.err(
                    "world.room.max",
                    format!(
                        "room max {:?} must exceed room min {:?} on every axis",
                        max.to_array(),
                        min.to_array()
                    ),
                ));
            }
            Room { min, max }
        }
    };
    Ok(World {
        gravity: ctx.vec3_or("world.gravity", w.gravity, d.gravity)?,
        wind: ctx.vec3_or("world.wind", w.wind, d.wind)?,
        drag: ctx.within_or("world.drag", w.drag, d.drag, &ranges::WORLD_DRAG)?,
        room,
        restitution: ctx.within_or(
            "world.restitution",
            w.restitution,
            d.restitution,
            &ranges::WORLD_RESTITUTION,
        )?,
        friction: ctx.within_or(
            "world.friction",
            w.friction,
            d.friction,
            &ranges::WORLD_FRICTION,
        )?,
    })
}

/// A length in metres for a message, to the micrometre (lengths computed in f32, such
/// as a box's corner, carry rounding in their last digits).
fn metres(v: f32) -> String {
    ranges::show((f64::from(v) * 1e6).round() / 1e6)
}

/// Objects must start at least the contact distance `d` apart: particles that start
/// closer would be pushed apart at the first step, and overlapping boxes would explode.
fn objects_apart(
    lattice: &Lattice,
    ctx: &Ctx<'_>,
    field: &dyn Fn(usize) -> String,
    d: f32,
) -> Result<(), SceneError> {
    let bodies = lattice.bodies();
    for (m, b) in bodies.iter().enumerate() {
        for (k, a) in bodies[..m].iter().enumerate() {
            let (alo, ahi) = (a.origin, a.origin + a.size());
            let (blo, bhi) = (b.origin, b.origin + b.size());
            let mut gap = (blo - ahi).max(alo - bhi).max_element();
            let mut what = if gap < 0.0 {
                "overlaps".to_string()
            } else {
                format!("is only {} m from", metres(gap))
            };
            // A shape's box holds places without particles: what counts is how near the
            // particles come (two balls whose boxes overlap at a corner are apart).
            if gap < d * (1.0 - 1e-4) && (a.shape.is_some() || b.shape.is_some()) {
                gap = nearest_particles(lattice, k, m, d);
                what = match metres(gap).as_str() {
                    "0" => "has particles where there are particles of".to_string(),
                    g => format!("has particles only {g} m from those of"),
                };
            }
            if gap < d * (1.0 - 1e-4) {
                return Err(ctx.err(
                    &format!("{}.origin", field(m)),
                    format!(
                        "{} {what} {}: objects start at least the contact distance d = 2 × contacts.radius = {} m apart, or their particles would be pushed apart at once",
                        field(m),
                        field(k),
                        metres(d)
                    ),
                ));
            }
        }
    }
    Ok(())
}

/// The least distance between a particle of body `k` and one of body `m` at rest, when
/// less than `d`; else `d` (found through a hash of `k`'s particles in cells of side `d`).
fn nearest_particles(lattice: &Lattice, k: usize, m: usize, d: f32) -> f32 {
    let of_body = |body: usize| {
        lattice
            .body_particles(body)
            .map(|i| lattice.rest_position(i))
    };
    let cell = |p: Vec3| (p / d).floor().as_ivec3();
    let mut grid: std::collections::HashMap<glam::IVec3, Vec<Vec3>> =
        std::collections::HashMap::new();
    for p in of_body(k) {
        grid.entry(cell(p)).or_default().push(p);
    }
    let mut nearest = d;
    for p in of_body(m) {
        let c = cell(p);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let Some(near) = grid.get(&(c + glam::IVec3::new(dx, dy, dz))) else {
                        continue;
                    };
                    for q in near {
                        nearest = nearest.min(p.distance(*q));
                    }
                }
            }
        }
    }
    nearest
}

/// `dt = "auto"` must give a step a run can finish with: at least [`MIN_AUTO_DT`]. Below
/// it the scene's material, mass or gravity lies far outside what the lattice simulates
/// (a stiffness of 1e12 N/m on a microgram, gravity of 1e38 m/s²), and one simulated
/// second would take more than a billion steps.
fn auto_dt_usable(params: &Params, lattice: &Lattice, ctx: &Ctx<'_>) -> Result<(), SceneError> {
    let dt = params.solver.dt;
    if !params.solver.auto_dt || dt >= MIN_AUTO_DT {
        return Ok(());
    }
    let omega = (0..lattice.bodies().len())
        .map(|k| lattice.body_params(k, params).stability().omega_max)
        .fold(0.0f32, f32::max);
    Err(ctx.err(
        "solver.dt",
        format!(
            "value \"auto\" gives {dt:e} s (the stability estimate's largest mode ω = {omega:e} rad/s, \
             gravity {:?} m/s²): allowed \"auto\" only where it gives at least {MIN_AUTO_DT:e} s; \
             lower the stiffness or the gravity, or raise the density or the mass",
            params.world.gravity.to_array()
        ),
    ))
}

/// The shortest step `dt = "auto"` may give \[s\]: below it a scene is refused at load.
pub const MIN_AUTO_DT: f32 = 1e-9;

fn contacts(c: &RawContacts, ctx: &Ctx<'_>, lattice: &Lattice) -> Result<Contacts, SceneError> {
    let d = Contacts::default();
    let radius = match &c.radius {
        None => None,
        Some(RawDt::Word(w)) if w == "auto" => None,
        Some(RawDt::Word(w)) => {
            return Err(ctx.err(
                "contacts.radius",
                format!(
                    "value \"{w}\" is not a radius: allowed a number of metres or \"auto\" (p/2)"
                ),
            ));
        }
        Some(RawDt::Seconds(r)) => {
            Some(ctx.within("contacts.radius", *r, &ranges::CONTACTS_RADIUS)? as f32)
        }
    };
    let contacts = Contacts {
        enabled: c.enabled.unwrap_or(d.enabled),
        radius,
        compliance: ctx.within_or(
            "contacts.compliance",
            c.compliance,
            d.compliance,
            &ranges::CONTACTS_COMPLIANCE,
        )?,
        damping: ctx.within_or(
            "contacts.damping",
            c.damping,
            d.damping,
            &ranges::CONTACTS_DAMPING,
        )?,
        friction: ctx.within_or(
            "contacts.friction",
            c.friction,
            d.friction,
            &ranges::CONTACTS_FRICTION,
        )?,
        iterations: ctx
            .int_within_opt(
                "contacts.iterations",
                c.iterations,
                &ranges::CONTACTS_ITERATIONS,
            )?
            .map_or(d.iterations, |v| v as u32),
    };
    // Beyond p·√3/2 the nearest pairs of a body at rest that are not lattice neighbours
    // would start out touching.
    let r = contacts.radius_on(lattice);
    let most = lattice.spacing * 3f32.sqrt() * 0.5;
    let least = lattice.spacing * 1e-3;
    if r < least {
        return Err(ctx.err(
            "contacts.radius",
            format!(
                "value {} is out of range: allowed >= {} (a thousandth of the smallest spacing p = {} m); a smaller sphere touches nothing before particles pass through each other",
                metres(r),
                metres(least),
                metres(lattice.spacing)
            ),
        ));
    }
    if r > most * (1.0 + 1e-6) {
        return Err(ctx.err(
            "contacts.radius",
            format!(
                "value {} is out of range: allowed > 0 and <= {} (p·√3/2 for the smallest spacing p = {} m); a larger sphere would touch particles that are not neighbours at rest",
                metres(r),
                metres(most),
                metres(lattice.spacing)
            ),
        ));
    }
    Ok(contacts)
}

fn material(
    m: &RawMaterial,
    ctx: &Ctx<'_>,
    prefix: &str,
    step: f32,
    mass: f32,
) -> Result<(Material, Option<String>), SceneError> {
    let key = |k: &str| format!("{prefix}.{k}");
    let mut preset = None;
    let mut mat = match (&m.preset, m.youngs_modulus) {
        (Some(_), Some(_)) => {
            return Err(ctx.err(
                &key("youngs_modulus"),
                format!("give either {prefix}.preset or {prefix}.youngs_modulus, not both"),
            ));
        }
        (None, Some(e)) => {
            let e = ctx.within(&key("youngs_modulus"), e, &ranges::MATERIAL_YOUNGS_MODULUS)?;
            let nu = match m.poisson_ratio {
                None => f64::from(DEFAULT_POISSON_RATIO),
                Some(nu) => ctx
                    .within(&key("poisson_ratio"), nu, &ranges::MATERIAL_POISSON_RATIO)
                    .map_err(|_| {
                        ctx.err(
                            &key("poisson_ratio"),
                            format!(
                                "value {} is out of range: allowed > 0 and <= {}. Springs that pull along the line between particles obey Cauchy's relation (C12 = C44), which caps a lattice's Poisson's ratio at 1/3, and above 0.3 its structural springs grow too weak to hold it together; 0.25 is the isotropic one. A nearly incompressible material (ν ≈ 0.5) needs a volume term this model does not have",
                                ranges::show(nu),
                                ranges::show(crate::params::MAX_POISSON_RATIO)
                            ),
                        )
                    })?,
            };
            let z = ctx.within(
                &key("damping_ratio"),
                m.damping_ratio.unwrap_or(f64::from(DEFAULT_DAMPING_RATIO)),
                &ranges::MATERIAL_DAMPING_RATIO,
            )?;
            Material::from_elastic(e as f32, nu as f32, z as f32, step, mass)
        }
        (p, None) => {
            let name = p.as_deref().unwrap_or("soft");
            let pr = MaterialPreset::from_name(name).ok_or_else(|| {
                ctx.err(
                    &key("preset"),
                    format!(
                        "value \"{name}\" is not a material preset: allowed {:?}",
                        MaterialPreset::NAMES
                    ),
                )
            })?;
            if m.damping_ratio.is_some() {
                return Err(ctx.err(
                    &key("damping_ratio"),
                    "damping_ratio goes with youngs_modulus, not with a preset",
                ));
            }
            if m.poisson_ratio.is_some() {
                return Err(ctx.err(
                    &key("poisson_ratio"),
                    "poisson_ratio goes with youngs_modulus, not with a preset (the presets have ν = 0.25)",
                ));
            }
            preset = Some(name.to_string());
            pr.material(step, mass)
        }
    };
    for (kind, raw) in [
        ("structural", &m.structural),
        ("shear", &m.shear),
        ("bend", &m.bend),
    ] {
        let Some(raw) = raw else { continue };
        let target: &mut SpringParams = match kind {
            "structural" => &mut mat.structural,
            "shear" => &mut mat.shear,
            _ => &mut mat.bend,
        };
        if let Some(k) = raw.stiffness {
            target.stiffness = ctx.within(
                &key(&format!("{kind}.stiffness")),
                k,
                &ranges::SPRING_STIFFNESS,
            )? as f32;
        }
        if let Some(c) = raw.damping {
            target.damping =
                ctx.within(&key(&format!("{kind}.damping")), c, &ranges::SPRING_DAMPING)? as f32;
        }
    }
    Ok((mat, preset))
}

fn solver(s: &RawSolver, ctx: &Ctx<'_>) -> Result<Solver, SceneError> {
    let d = Solver::default();
    let integrator = match &s.integrator {
        None => d.integrator,
        Some(name) => Integrator::from_name(name).ok_or_else(|| {
            ctx.err(
                "solver.integrator",
                format!(
                    "value \"{name}\" is not an integrator: allowed {:?}",
                    Integrator::NAMES
                ),
            )
        })?,
    };
    let (dt, auto_dt) = match &s.dt {
        None => (d.dt, false),
        Some(RawDt::Seconds(v)) => (
            ctx.within("solver.dt", *v, &ranges::SOLVER_DT)? as f32,
            false,
        ),
        Some(RawDt::Word(w)) if w == "auto" => (d.dt, true),
        Some(RawDt::Word(w)) => {
            return Err(ctx.err(
                "solver.dt",
                format!(
                    "value \"{w}\" is not a step: give seconds ({}) or \"auto\"",
                    ranges::SOLVER_DT.allowed()
                ),
            ));
        }
    };
    Ok(Solver {
        integrator,
        dt,
        auto_dt,
        integrations: ctx
            .int_within_opt("solver.substeps", s.substeps, &ranges::SOLVER_SUBSTEPS)?
            .map_or(d.integrations, |v| v as u32),
        iterations: ctx
            .int_within_opt(
                "solver.iterations",
                s.iterations,
                &ranges::SOLVER_ITERATIONS,
            )?
            .map_or(d.iterations, |v| v as u32),
    })
}

/// The particles of body `body` that its pins (`{object}.pin`) hold.
fn pins(
    list: &[RawPin],
    ctx: &Ctx<'_>,
    object: &str,
    lattice: &Lattice,
    body: usize,
) -> Result<Vec<usize>, SceneError> {
    const FACES: [&str; 6] = ["bottom", "top", "left", "right", "back", "front"];
    let mut out = Vec::new();
    let last = lattice.bodies()[body].dims.map(|d| d - 1);
    let mine = |i: usize| lattice.body_coords(i).filter(|(k, _)| *k == body);
    for (k, pin) in list.iter().enumerate() {
        let field = format!("{object}.pin[{k}]");
        let keep: Box<dyn Fn(usize) -> bool> = match (&pin.face, pin.min, pin.max) {
            (Some(face), None, None) => {
                let (axis, at) = match face.as_str() {
                    "bottom" => (1, 0),
                    "top" => (1, last[1]),
                    "left" => (0, 0),
                    "right" => (0, last[0]),
                    "back" => (2, 0),
                    "front" => (2, last[2]),
                    _ => {
                        return Err(ctx.err(
                            &format!("{field}.face"),
                            format!("value \"{face}\" is not a face: allowed {FACES:?}"),
                        ));
                    }
                };
                Box::new(move |i| mine(i).is_some_and(|(_, c)| c[axis] == at))
            }
            (None, Some(min), Some(max)) => {
                let (min, max) = (
                    ctx.vec3(&format!("{field}.min"), min)?,
                    ctx.vec3(&format!("{field}.max"), max)?,
                );
                if let Some(axis) = (0..3).find(|&a| min[a] > max[a]) {
                    return Err(ctx.err(
                        &format!("{field}.max"),
                        format!(
                            "max[{axis}] = {} lies below min[{axis}] = {}: allowed a box with min ≤ max on every axis",
                            max[axis], min[axis]
                        ),
                    ));
                }
                Box::new(move |i| {
                    let p = lattice.rest_position(i);
                    mine(i).is_some() && p.cmpge(min).all() && p.cmple(max).all()
                })
            }
            _ => {
                return Err(ctx.err(
                    &field,
                    "a pin is either `face = \"…\"` or a box `min = [..], max = [..]`",
                ));
            }
        };
        let before = out.len();
        out.extend((0..lattice.len()).filter(|&i| keep(i)));
        if out.len() == before {
            let b = &lattice.bodies()[body];
            let (lo, hi) = (b.origin, b.origin + b.size());
            return Err(ctx.err(
                &field,
                format!(
                    "the pin holds no particle of the object (its particles lie from [{}] to [{}] m at rest): allowed a pin that holds some",
                    lo.to_array().map(|v| v.to_string()).join(", "),
                    hi.to_array().map(|v| v.to_string()).join(", ")
                ),
            ));
        }
    }
    out.sort_unstable();
    out.dedup();
    Ok(out)
}

/// The paper's predefined blade: over the top face, its edge along the top face's diagonal
/// (reaching a quarter of its length past both corners, so that a body that bulged
/// under its weight is still cut through), cutting downwards.
///
/// The diagonal of a grid of cx × cz cells passes through lattice points, and a particle
/// lying on the blade plane sits on neither side: it wobbles across while the blade goes
/// by and keeps the halves joined. So the plane is moved sideways by half the spacing of
/// the lattice lines parallel to it, g·p / (2·√(cx² + cz²)) with g = gcd(cx, cz), which
/// puts it as far as possible from every particle.
///
/// With several objects it goes over the one whose top is highest (the top of a stack).
pub fn above_diagonal(lattice: &Lattice) -> (Vec3, Vec3, Vec3) {
    let top = |b: &crate::lattice::Body| b.origin.y + b.size().y;
    let body = lattice
        .bodies()
        .iter()
        .reduce(|best, b| if top(b) > top(best) { b } else { best })
        .expect("a lattice has a body");
    let lo = body.origin;
    let hi = lo + body.size();
    let y = hi.y + 0.5 * body.spacing;
    let (c0, c1) = (Vec3::new(lo.x, y, lo.z), Vec3::new(hi.x, y, hi.z));
    let ext = (c1 - c0) * 0.25;
    let (cx, cz) = (body.dims[0] - 1, body.dims[2] - 1);
    let g = gcd(cx, cz).max(1) as f32;
    let diagonal = ((cx * cx + cz * cz) as f32).sqrt().max(1.0);
    let along = (c1 - c0).normalize_or(Vec3::X);
    let side = along.cross(Vec3::Y).normalize_or(Vec3::Z) * (0.5 * g * body.spacing / diagonal);
    let (a, b) = (c0 - ext + side, c1 + ext + side);
    (a, b, a + Vec3::Y)
}

/// The key of a blade or action that a blade error is about.
fn blade_error_field(e: &BladeError) -> &'static str {
    match e {
        BladeError::Ds { .. } => "step",
        BladeError::Width(_) => "width",
        BladeError::EdgeDegenerate { .. } => "b",
        BladeError::DirectionDegenerate { .. } => "d",
        BladeError::NotFinite { field, .. } => match *field {
            "A" => "a",
            "B" => "b",
            _ => "d",
        },
    }
}

fn gcd(a: usize, b: usize) -> usize {
    if b == 0 { a } else { gcd(b, a % b) }
}

fn blades(
    list: &[RawBlade],
    ctx: &Ctx<'_>,
    lattice: &Lattice,
) -> Result<Vec<NamedBlade>, SceneError> {
    let mut out: Vec<NamedBlade> = Vec::new();
    for (k, rb) in list.iter().enumerate() {
        let f = |name: &str| format!("blades[{k}].{name}");
        if out.iter().any(|b| b.name == rb.name) {
            return Err(ctx.err(
                &f("name"),
                format!("another blade is already named \"{}\"", rb.name),
            ));
        }
        let (a, b, d) = match (&rb.preset, rb.a, rb.b, rb.d) {
            (Some(p), None, None, None) if p == "above-diagonal" => above_diagonal(lattice),
            (Some(p), None, None, None) => {
                return Err(ctx.err(
                    &f("preset"),
                    format!("value \"{p}\" is not a blade preset: allowed [\"above-diagonal\"]"),
                ));
            }
            (None, Some(a), Some(b), Some(d)) => (
                ctx.vec3(&f("a"), a)?,
                ctx.vec3(&f("b"), b)?,
                ctx.vec3(&f("d"), d)?,
            ),
            (Some(_), ..) => {
                return Err(ctx.err(
                    &f("preset"),
                    "a blade is given by `preset` or by its points `a`, `b` and `d`, not both",
                ));
            }
            (None, a, b, d) => {
                return Err(ctx.err(
                    &f("name"),
                    format!(
                        "a blade needs `preset` or all three points `a`, `b` and `d`: {} missing",
                        missing_points(a, b, d)
                    ),
                ));
            }
        };
        let p = f64::from(lattice.spacing);
        let width = ctx.within(
            &f("width"),
            rb.width.unwrap_or(2.0 * p),
            &ranges::BLADE_WIDTH,
        )?;
        // The key is `step`; the value is the blade's Δs.
        let ds = ctx.finite(&f("step"), rb.step.unwrap_or(0.25 * p))?;
        let blade = Blade::new(a, b, d, width as f32, ds as f32).map_err(|e| {
            if rb.preset.is_some() && !matches!(e, BladeError::Ds { .. } | BladeError::Width(_)) {
                // The user wrote no points: the preset could not place them.
                return ctx.err(
                    &f("preset"),
                    format!(
                        "the above-diagonal blade runs along the diagonal of the object's top face, and this object has none ({e}); give a, b and d instead"
                    ),
                );
            }
            ctx.err(&f(blade_error_field(&e)), e.to_string())
        })?;
        let d = BladeContact::default();
        let contact = BladeContact {
            enabled: rb.obstacle.unwrap_or(d.enabled),
            friction: ctx.within_or(
                &f("friction"),
                rb.friction,
                d.friction,
                &ranges::BLADE_FRICTION,
            )?,
            compliance: ctx.within_or(
                &f("compliance"),
                rb.compliance,
                d.compliance,
                &ranges::BLADE_COMPLIANCE,
            )?,
        };
        out.push(NamedBlade {
            name: rb.name.clone(),
            blade,
            contact,
        });
    }
    Ok(out)
}

/// The blade presets an action may name without the scene declaring them.
const BLADE_PRESETS: [&str; 1] = ["above-diagonal"];

/// An action may name a blade preset the scene does not declare, as in
/// `[[actions]] at = 0.5, blade = "above-diagonal", cut = 0.3`: the preset is added with
/// the default width (2p) and Δs (p/4).
fn implicit_preset_blades(
    actions: &[RawAction],
    ctx: &Ctx<'_>,
    lattice: &Lattice,
    blades: &mut Vec<NamedBlade>,
) -> Result<(), SceneError> {
    for (k, ra) in actions.iter().enumerate() {
        if blades.iter().any(|b| b.name == ra.blade) || !BLADE_PRESETS.contains(&ra.blade.as_str())
        {
            continue;
        }
        let (a, b, d) = above_diagonal(lattice);
        let p = lattice.spacing;
        let blade = Blade::new(a, b, d, 2.0 * p, 0.25 * p)
            .map_err(|e| ctx.err(&format!("actions[{k}].blade"), e.to_string()))?;
        blades.push(NamedBlade::new(ra.blade.clone(), blade));
    }
    Ok(())
}

/// The scene's actions; `dt` is the scene's step, against which a stroke's speed is
/// checked.
fn actions(
    list: &[RawAction],
    ctx: &Ctx<'_>,
    blades: &[NamedBlade],
    dt: f32,
) -> Result<Vec<Action>, SceneError> {
    let mut out = Vec::new();
    for (k, ra) in list.iter().enumerate() {
        let f = |name: &str| format!("actions[{k}].{name}");
        let at = ctx.within(&f("at"), ra.at, &ranges::ACTION_AT)?;
        let blade = blades
            .iter()
            .position(|b| b.name == ra.blade)
            .ok_or_else(|| {
                let names: Vec<&str> = blades.iter().map(|b| b.name.as_str()).collect();
                ctx.err(
                    &f("blade"),
                    format!(
                        "no blade named \"{}\": the scene's blades are {names:?}",
                        ra.blade
                    ),
                )
            })?;
        let kind = match (ra.cut, ra.retract, ra.a, ra.b, ra.d, ra.aim) {
            (Some(c), None, None, None, None, None) => {
                ActionKind::Cut(ctx.within(&f("cut"), c, &ranges::ACTION_DISTANCE)? as f32)
            }
            (None, Some(r), None, None, None, None) => {
                ActionKind::Retract(ctx.within(&f("retract"), r, &ranges::ACTION_DISTANCE)? as f32)
            }
            (None, None, Some(a), Some(b), Some(d), None) => {
                let (a, b, d) = (
                    ctx.vec3(&f("a"), a)?,
                    ctx.vec3(&f("b"), b)?,
                    ctx.vec3(&f("d"), d)?,
                );
                let mut probe = blades[blade].blade;
                probe.reposition(a, b, d).map_err(|e| {
                    // Coincident points are the pair's fault; the action names the first.
                    let key = match e {
                        BladeError::EdgeDegenerate { .. } => "a",
                        _ => blade_error_field(&e),
                    };
                    ctx.err(&f(key), e.to_string())
                })?;
                ActionKind::Reposition { a, b, d }
            }
            (None, None, None, None, None, Some(d)) => ActionKind::Aim(ctx.vec3(&f("aim"), d)?),
            (None, None, a, b, d, None) if a.is_some() || b.is_some() || d.is_some() => {
                let first = if a.is_some() {
                    "a"
                } else if b.is_some() {
                    "b"
                } else {
                    "d"
                };
                return Err(ctx.err(
                    &f(first),
                    format!(
                        "a reposition gives all three blade points `a`, `b` and `d`: {} missing",
                        missing_points(a, b, d)
                    ),
                ));
            }
            _ => {
                return Err(ctx.err(
                    &f("at"),
                    "an action does exactly one of: `cut = distance`, `retract = distance`, `a`/`b`/`d` (reposition) or `aim = D`",
                ));
            }
        };
        // Δs is checked by the blade itself, against its width.
        let ds = match ra.step {
            None => None,
            Some(ds) => {
                let ds = ctx.finite(&f("step"), ds)? as f32;
                let mut probe = blades[blade].blade;
                probe
                    .set_ds(ds)
                    .map_err(|e| ctx.err(&f("step"), e.to_string()))?;
                Some(ds)
            }
        };
        if let ActionKind::Cut(d) | ActionKind::Retract(d) = kind {
            let step_ds = ds.unwrap_or(blades[blade].blade.ds());
            if d / step_ds > crate::sim::MAX_BLADE_MOVES {
                let key = if matches!(kind, ActionKind::Cut(_)) {
                    "cut"
                } else {
                    "retract"
                };
                return Err(ctx.err(
                    &f(key),
                    format!(
                        "a stroke of {d} m in moves of Δs = {step_ds} m is {} blade moves; at most {} (raise the blade's Δs, its `step`, or shorten the stroke)",
                        ranges::show(f64::from(d / step_ds)),
                        crate::sim::MAX_BLADE_MOVES
                    ),
                ));
            }
        }
        let pace = Pace::from_keys(ra.every, ra.speed).map_err(|(key, m)| ctx.err(&f(key), m))?;
        out.push(Action {
            at,
            blade,
            kind,
            ds,
            pace,
        });
    }
    for (k, (a, ds)) in out.iter().zip(ds_at_each_action(blades, &out)).enumerate() {
        if let Pace::Speed(v) = a.pace
            && !a.pace.fits_a_step(ds, dt)
        {
            return Err(ctx.err(
                &format!("actions[{k}].speed"),
                format!(
                    "{v} m/s at Δs = {ds} m is {} blade moves in one step of {dt} s; at most {MAX_MOVES_PER_STEP} (lower the speed or raise the blade's Δs, its `step`)",
                    ranges::show(f64::from(a.pace.moves_per_step(ds, dt)))
                ),
            ));
        }
    }
    aims_off_the_edge(&out, blades, ctx)?;
    Ok(out)
}

/// The blade points of `a`, `b`, `d` not given, as a message lists them (`` `b`, `d` ``).
fn missing_points(a: Option<[f64; 3]>, b: Option<[f64; 3]>, d: Option<[f64; 3]>) -> String {
    [("a", a), ("b", b), ("d", d)]
        .iter()
        .filter(|(_, v)| v.is_none())
        .map(|(k, _)| format!("`{k}`"))
        .collect::<Vec<_>>()
        .join(", ")
}

/// An `aim = D` must not lie on the line of the blade's edge, where it would give no
/// direction: checked wherever the scene says where the edge is by then (the blade as
/// loaded, or a reposition before it). After a cut or a retraction the edge has moved
/// by an amount that depends on the timing, and the simulation reports a bad aim then.
fn aims_off_the_edge(
    actions: &[Action],
    blades: &[NamedBlade],
    ctx: &Ctx<'_>,
) -> Result<(), SceneError> {
    let mut order: Vec<usize> = (0..actions.len()).collect();
    order.sort_by(|&a, &b| actions[a].at.total_cmp(&actions[b].at));
    let mut known: Vec<Option<Blade>> = blades.iter().map(|b| Some(b.blade)).collect();
    for k in order {
        let a = &actions[k];
        match a.kind {
            ActionKind::Cut(_) | ActionKind::Retract(_) => known[a.blade] = None,
            ActionKind::Reposition { a: pa, b: pb, d } => {
                let mut blade = blades[a.blade].blade;
                known[a.blade] = blade.reposition(pa, pb, d).ok().map(|_| blade);
            }
            ActionKind::Aim(d) => {
                if let Some(blade) = &mut known[a.blade] {
                    blade
                        .aim(d)
                        .map_err(|e| ctx.err(&format!("actions[{k}].aim"), e.to_string()))?;
                }
            }
        }
    }
    Ok(())
}

/// Each action's blade Δs as it starts: the blade's own, as the actions before it left
/// it, in the order the simulation runs them (by `at`, ties in the scene's order).
fn ds_at_each_action(blades: &[NamedBlade], actions: &[Action]) -> Vec<f32> {
    let mut order: Vec<usize> = (0..actions.len()).collect();
    order.sort_by(|&a, &b| actions[a].at.total_cmp(&actions[b].at));
    let mut ds: Vec<f32> = blades.iter().map(|b| b.blade.ds()).collect();
    let mut at_start = vec![0.0; actions.len()];
    for k in order {
        let a = &actions[k];
        if let Some(new) = a.ds {
            ds[a.blade] = new;
        }
        at_start[k] = ds[a.blade];
    }
    at_start
}
