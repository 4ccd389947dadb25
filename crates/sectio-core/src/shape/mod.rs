//! Objects of any shape: a triangle mesh (OBJ, STL, PLY) voxelised into its body's grid.
//!
//! # Decision: a box grid with absent particles, not a sparse lattice
//!
//! A mesh object is a body like a box: a grid of `dims` particles at its spacing, in its
//! own x-slabs of the lattice. Grid positions outside the shape are *absent* particles,
//! the flag the lattice already has for the padding between objects of different sizes
//! ([`crate::state::flags::ABSENT`]: no springs, no mass, never drawn, in no piece), so
//! the step, the cut, the pieces and the GPU keep the one row layout they are fast on and
//! no loop has a case of its own for shapes. The price is the absent positions of the
//! grid around the shape (`sectio info` counts them): a sphere fills π/6 of its box, 52 %
//! (a little more with the cells the surface crosses).
//!
//! # Which particles, and how heavy
//!
//! The voxeliser ([`voxel`]) finds which grid points lie inside the mesh and each cell's
//! *inside fraction*. A cell holds material when part of it is inside (or a corner is);
//! a particle exists when it is a corner of such a cell. The fractions then replace the
//! box's whole cells in the two shares of the materials' model (`params.rs`): a
//! particle weighs ρ·p³ times the fractions of its eight cells over eight, and a spring's
//! constants are scaled by the mean fraction of the cells it borders, so the object
//! weighs ρ times the mesh's volume, and a cell cut in part by the surface is as stiff
//! as the material in it. A cell with material counts at least [`MIN_FRACTION`]: the
//! shares are stored in 1/128ths, and a particle much lighter than its springs' shares
//! would make the explicit step unstable; this adds at most a sixteenth of a cell where
//! the surface only grazes one (0.1 % of a sphere's volume at r = 10 p).
//!
//! # The true surface
//!
//! Particles outside the mesh but present (corners of the cells the surface crosses)
//! carry material, but are not drawn: the surface (`crate::surface`) treats the edge
//! from an inside particle to an outside one as cut, at the point where the mesh crosses
//! it ([`Shape::crossing`], kept like the blade's crossings, by spring), so the outer
//! surface goes through the mesh's own crossings with the lattice's edges, moves with
//! the material, and the blade's cut faces join it in the same cells without cracks.

pub mod mesh;
pub mod voxel;

use std::collections::HashMap;

use glam::{DVec3, Vec3};

use crate::cut::Crossing;
use crate::lattice::OFFSETS;
use mesh::{Closure, TriMesh};

/// Rows cast per cell and axis for its inside fraction (`samples²` rows per cell), for
/// a mesh whose triangles meet as `closure` says. A face parallel to the rows is placed
/// to within half a sample: with 8, the volume of an axis-aligned 0.1 m cube at 16
/// spacings from 4 to 12 mm is within 1.25 % (with 4: 1.98 %), a sphere's within 0.93 %
/// (0.99 %), for about a quarter more voxelising time (`sectio info`; `sectio bench
/// --shapes`: 624 against 504 ms, medians of 3).
/// An open mesh takes 4: each of its rows costs a winding number per triangle per
/// stretch, so 8 would cost it four times as much.
pub fn samples(closure: Closure) -> usize {
    match closure {
        Closure::Open => 4,
        Closure::Oriented | Closure::Closed => 8,
    }
}

/// The least fraction a cell with material counts (module docs).
pub const MIN_FRACTION: f32 = 1.0 / 16.0;

/// Where the surface crosses an edge is kept this far from either end (in units of the
/// edge), so that no surface triangle folds onto a particle.
const END_MARGIN: f32 = 0.02;

/// A mesh voxelised into a grid (module docs).
#[derive(Debug)]
pub struct Shape {
    /// Unique in the process: two shapes are the same shape only if they are one.
    id: u64,
    /// Particles along x, y, z.
    pub dims: [usize; 3],
    /// The grid's particle (0, 0, 0) \[m\].
    pub origin: Vec3,
    pub spacing: f32,
    present: Vec<bool>,
    inside: Vec<bool>,
    /// Per cell, `(cx * (ny - 1) + cy) * (nz - 1) + cz`.
    fraction: Vec<f32>,
    /// Per row (x, y), at `x * ny + y`: the z of its first particle and one past its
    /// last ([0, 0]: none).
    rows: Vec<[u32; 2]>,
    /// Per spring from an inside particle to an outside one, by (lower particle, bit).
    crossings: HashMap<u64, Crossing>,
    /// Per cell whose diagonal from corner 0 to corner 7 runs from inside the mesh to
    /// outside it: where the mesh crosses it, from corner 0.
    diagonals: HashMap<u64, f32>,
    /// What the mesh was.
    pub closure: Closure,
    pub triangles: usize,
    pub parts: usize,
    /// The volume the mesh encloses \[m³\], each place counted by its winding number (for
    /// an oriented mesh whose parts do not overlap, the volume inside it).
    pub mesh_volume: f64,
}

impl PartialEq for Shape {
    fn eq(&self, other: &Self) -> bool {
        self.id == other.id
    }
}

impl Shape {
    /// The grid for a mesh whose box is `lo` to `hi` at `spacing`: from `lo`, whole
    /// cells enough to hold it, so that a mesh on the floor has particles on the floor
    /// (origin, dims). An extent a whole number of cells long, to within the rounding of
    /// 32-bit coordinates (mesh files hold f32: a 0.1 m cube is 0.100000001 m), gets that
    /// many cells, its far faces on the last lattice plane as its near ones lie on the
    /// first; counting it as poking into one more cell added a layer of cells that the
    /// surface only grazes (+4.55 % of a 0.1 m cube's mass at 2 cm, +2.07 % at 1 cm).
    pub fn grid_of(lo: DVec3, hi: DVec3, spacing: f64) -> (DVec3, [usize; 3]) {
        let extent = hi - lo;
        let far = lo.abs().max(hi.abs()).max_element();
        // In cells: f32's rounding of the farthest coordinate, many times over, and at
        // least a ten-thousandth of a cell.
        let slack = (16.0 * f64::from(f32::EPSILON) * far / spacing).max(1e-4);
        let cells = extent.to_array().map(|e| {
            let c = e / spacing;
            let whole = c.round();
            if whole >= 1.0 && (c - whole).abs() <= slack {
                whole as usize
            } else {
                c.floor() as usize + 1
            }
        });
        (lo, cells.map(|c| c + 1))
    }

    /// Voxelise `mesh` (placed in world coordinates) at `spacing` (module docs), on the
    /// grid [`Shape::grid_of`] gives.
    pub fn of_mesh(mesh: &TriMesh, spacing: f64) -> Shape {
        let (lo, hi) = mesh.bounds();
        let (origin, dims) = Shape::grid_of(lo, hi, spacing);
        Shape::of_mesh_in(mesh, mesh.closure(), origin, spacing, dims)
    }

    /// Voxelise `mesh`, whose triangles meet as `closure` says ([`TriMesh::closure`]), on
    /// the grid of `dims` particles at `spacing` from `origin` (a body's: the shape fills
    /// exactly its grid).
    pub fn of_mesh_in(
        mesh: &TriMesh,
        closure: Closure,
        origin: DVec3,
        spacing: f64,
        dims: [usize; 3],
    ) -> Shape {
        let caster = voxel::Caster::new(mesh, closure, origin, spacing, dims);
        let inside = caster.inside_particles(dims);
        let mut fraction = caster.cell_fractions(samples(closure));
        let cells = dims.map(|d| d - 1);
        let particle = |c: [usize; 3]| (c[0] * dims[1] + c[1]) * dims[2] + c[2];
        let corners = |c: [usize; 3]| {
            (0..8).map(move |k| particle([c[0] + (k & 1), c[1] + ((k >> 1) & 1), c[2] + (k >> 2)]))
        };
        let mut present = vec![false; inside.len()];
        for cx in 0..cells[0] {
            for cy in 0..cells[1] {
                for cz in 0..cells[2] {
                    let id = (cx * cells[1] + cy) * cells[2] + cz;
                    let c = [cx, cy, cz];
                    let holds = fraction[id] > 0.0 || corners(c).any(|p| inside[p]);
                    fraction[id] = if holds {
                        fraction[id].max(MIN_FRACTION)
                    } else {
                        0.0
                    };
                    if holds {
                        corners(c).for_each(|p| present[p] = true);
                    }
                }
            }
        }
        let mut shape = Shape {
            id: crate::cut::next_generation(),
            dims,
            origin: origin.as_vec3(),
            spacing: spacing as f32,
            present,
            inside,
            fraction,
            rows: Vec::new(),
            crossings: HashMap::new(),
            diagonals: HashMap::new(),
            closure,
            triangles: mesh.triangles.len(),
            parts: mesh.parts(),
            mesh_volume: mesh.signed_volume().abs(),
        };
        shape.rows = shape.find_row_spans();
        shape.crossings = shape.find_crossings(&caster);
        shape.diagonals = shape.find_diagonals(&caster);
        shape
    }

    fn index(&self, c: [usize; 3]) -> usize {
        (c[0] * self.dims[1] + c[1]) * self.dims[2] + c[2]
    }

    fn coords(&self, i: usize) -> [usize; 3] {
        let [_, ny, nz] = self.dims;
        [i / (ny * nz), (i / nz) % ny, i % nz]
    }

    /// The neighbour of grid point `c` through bit `b`, inside the grid.
    fn neighbour(&self, c: [usize; 3], b: usize) -> Option<[usize; 3]> {
        let mut n = [0; 3];
        for a in 0..3 {
            let v = c[a] as i64 + i64::from(OFFSETS[b][a]);
            if v < 0 || v >= self.dims[a] as i64 {
                return None;
            }
            n[a] = v as usize;
        }
        Some(n)
    }

    /// The crossing of every edge (structural and shear springs: the cells' edges and
    /// face diagonals) from an inside particle to a present outside one.
    fn find_crossings(&self, caster: &voxel::Caster) -> HashMap<u64, Crossing> {
        use rayon::prelude::*;
        let grid = |c: [usize; 3]| DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64);
        let found: Vec<(u64, Crossing)> = (0..self.inside.len())
            .into_par_iter()
            .filter(|&i| self.inside[i])
            .flat_map_iter(|i| {
                let c = self.coords(i);
                (0..18).filter_map(move |b| {
                    let n = self.neighbour(c, b)?;
                    let j = self.index(n);
                    if !self.present[j] || self.inside[j] {
                        return None;
                    }
                    let (from, to) = (grid(c), grid(n));
                    let (s, normal) = caster
                        .segment_crossing(from, to)
                        .unwrap_or((0.5, (to - from).normalize()));
                    let normal = if normal.dot(to - from) < 0.0 {
                        -normal
                    } else {
                        normal
                    };
                    let s = (s as f32).clamp(END_MARGIN, 1.0 - END_MARGIN);
                    let (lo, bit, t) = if i < j {
                        (i, b, s)
                    } else {
                        (j, b ^ 1, 1.0 - s)
                    };
                    let crossing = Crossing {
                        t,
                        normal: normal.as_vec3().to_array(),
                    };
                    Some((key(lo, bit), crossing))
                })
            })
            .collect();
        found.into_iter().collect()
    }

    /// Where the mesh crosses each cell's diagonal from corner 0 to corner 7 (the
    /// surface's tetrahedra share it), for the diagonals from inside to outside.
    fn find_diagonals(&self, caster: &voxel::Caster) -> HashMap<u64, f32> {
        use rayon::prelude::*;
        let cells = self.dims.map(|d| d - 1);
        (0..cells[0] * cells[1] * cells[2])
            .into_par_iter()
            .filter_map(|id| {
                let c = [
                    id / (cells[1] * cells[2]),
                    (id / cells[2]) % cells[1],
                    id % cells[2],
                ];
                let far = [c[0] + 1, c[1] + 1, c[2] + 1];
                let (a, b) = (self.inside[self.index(c)], self.inside[self.index(far)]);
                if a == b || !self.present[self.index(c)] || !self.present[self.index(far)] {
                    return None;
                }
                let grid = |c: [usize; 3]| DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64);
                let (from, to) = if a { (c, far) } else { (far, c) };
                let s = caster
                    .segment_crossing(grid(from), grid(to))
                    .map_or(0.5, |(s, _)| s as f32)
                    .clamp(END_MARGIN, 1.0 - END_MARGIN);
                Some((id as u64, if a { s } else { 1.0 - s }))
            })
            .collect()
    }

    /// Where the mesh crosses the diagonal from corner 0 to corner 7 of the cell whose
    /// lowest corner is `c`, from corner 0, when one end is inside and the other not.
    pub fn diagonal(&self, c: [usize; 3]) -> Option<f32> {
        let cells = self.dims.map(|d| d - 1);
        let id = (c[0] * cells[1] + c[1]) * cells[2] + c[2];
        self.diagonals.get(&(id as u64)).copied()
    }

    /// Each row's first and last particle ([`Shape::rows`]).
    fn find_row_spans(&self) -> Vec<[u32; 2]> {
        self.present
            .chunks(self.dims[2])
            .map(
                |row| match (row.iter().position(|&p| p), row.iter().rposition(|&p| p)) {
                    (Some(f), Some(l)) => [f as u32, l as u32 + 1],
                    _ => [0; 2],
                },
            )
            .collect()
    }

    /// The z of row (x, y)'s first particle and one past its last (empty: none).
    pub fn row_span(&self, x: usize, y: usize) -> std::ops::Range<usize> {
        let [z0, z1] = self.rows[x * self.dims[1] + y];
        z0 as usize..z1 as usize
    }

    /// Whether grid point `c` is a particle.
    pub fn is_present(&self, c: [usize; 3]) -> bool {
        self.present[self.index(c)]
    }

    /// Whether grid point `c` lies inside the mesh (a present particle that does not is a
    /// corner of a cell the surface crosses).
    pub fn is_inside(&self, c: [usize; 3]) -> bool {
        self.inside[self.index(c)]
    }

    /// The inside fraction of the cell whose lowest corner is `c` (0 beyond the grid).
    pub fn fraction(&self, c: [i64; 3]) -> f32 {
        let cells = self.dims.map(|d| d as i64 - 1);
        if (0..3).any(|a| c[a] < 0 || c[a] >= cells[a]) {
            return 0.0;
        }
        let id = (c[0] * cells[1] + c[1]) * cells[2] + c[2];
        self.fraction[id as usize]
    }

    /// The particles (present grid points).
    pub fn particles(&self) -> usize {
        self.present.iter().filter(|&&p| p).count()
    }

    /// The volume of the cells' fractions \[m³\]: what the particles' masses stand for.
    pub fn volume(&self) -> f64 {
        let cells: f64 = self.fraction.iter().map(|&f| f64::from(f)).sum();
        cells * f64::from(self.spacing).powi(3)
    }

    /// Where the surface crosses the spring from grid point `lo` along bit `bit` (toward
    /// a higher index), when it runs from an inside particle to an outside one.
    pub fn crossing(&self, lo: [usize; 3], bit: usize) -> Option<&Crossing> {
        self.crossings.get(&key(self.index(lo), bit))
    }

    /// The springs the surface crosses.
    pub fn crossings(&self) -> usize {
        self.crossings.len()
    }
}

fn key(lo: usize, bit: usize) -> u64 {
    lo as u64 * 32 + bit as u64
}
