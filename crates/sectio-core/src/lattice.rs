//! The lattice: a box of particles on a regular grid and its 24 spring directions.
//!
//! The grid *is* the topology. Particle `(ix, iy, iz)` has index `(ix * ny + iy) * nz + iz`
//! (z fastest, the same layout as `../shared/peers`), and its springs go to the neighbours at
//! the fixed offsets of [`OFFSETS`]. Bit `b` of a particle's alive mask is the spring to
//! `OFFSETS[b]`; bit `b ^ 1` is the opposite direction, so spring `(i, b)` is also spring
//! `(i + offset(b), b ^ 1)`, and the two bits are always set and cleared together.

use std::sync::Arc;

use glam::{IVec3, Vec3};
use serde::Serialize;

use crate::cut::Crossing;
use crate::params::{Material, Params};
use crate::shape::Shape;

/// The three kinds of spring (SPEC §1), each with its own stiffness and damping.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum SpringKind {
    /// ±1 on one axis, rest length p.
    Structural = 0,
    /// ±1 on two axes (face diagonals), rest length p√2.
    Shear = 1,
    /// ±2 on one axis, rest length 2p.
    Bend = 2,
}

impl SpringKind {
    pub const ALL: [SpringKind; 3] = [SpringKind::Structural, SpringKind::Shear, SpringKind::Bend];

    pub fn name(self) -> &'static str {
        match self {
            SpringKind::Structural => "structural",
            SpringKind::Shear => "shear",
            SpringKind::Bend => "bend",
        }
    }
}

/// Spring directions per particle: bits of the alive mask.
pub const BITS: usize = 24;

/// Neighbour offsets, ordered so that `OFFSETS[b ^ 1] == -OFFSETS[b]`.
pub const OFFSETS: [[i32; 3]; BITS] = [
    [1, 0, 0],
    [-1, 0, 0],
    [0, 1, 0],
    [0, -1, 0],
    [0, 0, 1],
    [0, 0, -1],
    [1, 1, 0],
    [-1, -1, 0],
    [1, -1, 0],
    [-1, 1, 0],
    [1, 0, 1],
    [-1, 0, -1],
    [1, 0, -1],
    [-1, 0, 1],
    [0, 1, 1],
    [0, -1, -1],
    [0, 1, -1],
    [0, -1, 1],
    [2, 0, 0],
    [-2, 0, 0],
    [0, 2, 0],
    [0, -2, 0],
    [0, 0, 2],
    [0, 0, -2],
];

/// The bit whose spring goes to the neighbour at `offset`, if any spring does.
pub fn bit_of_offset(offset: [i32; 3]) -> Option<usize> {
    OFFSETS.iter().position(|&o| o == offset)
}

/// The bit of the same spring seen from its other end (the opposite direction).
pub const fn twin_bit(b: u32) -> u32 {
    b ^ 1
}

/// Break spring (`i`, bit `b`) whose other end is `j`: its two bits, on both ends, are
/// always cleared together. Returns false if it was already broken.
#[inline]
pub fn break_spring(alive: &mut [u32], i: usize, j: usize, b: u32) -> bool {
    let was_alive = alive[i] & (1 << b) != 0;
    alive[i] &= !(1 << b);
    alive[j] &= !(1 << twin_bit(b));
    was_alive
}

/// The kind of the spring in bit `b`.
pub const fn kind_of_bit(b: usize) -> SpringKind {
    if b < 6 {
        SpringKind::Structural
    } else if b < 18 {
        SpringKind::Shear
    } else {
        SpringKind::Bend
    }
}

/// Rest length of bit `b`'s spring in units of the spacing p.
pub fn rest_factor(b: usize) -> f32 {
    match kind_of_bit(b) {
        SpringKind::Structural => 1.0,
        SpringKind::Shear => std::f32::consts::SQRT_2,
        SpringKind::Bend => 2.0,
    }
}

/// Most objects ([`Body`]s) one lattice holds: the GPU keeps their spring constants in
/// one uniform block.
pub const MAX_BODIES: usize = 8;

/// One object of a lattice: a box of `dims` particles at spacing `spacing` from `origin`,
/// stored in the x-slabs `slabs` of the lattice's grid; with a [`Shape`], only the grid
/// points of the shape are particles (`crate::shape`).
#[derive(Clone, Debug, PartialEq)]
pub struct Body {
    /// The lattice's x-slabs (first, end) that hold this body.
    pub slabs: std::ops::Range<usize>,
    /// Particles along x, y, z.
    pub dims: [usize; 3],
    /// Spacing p between neighbouring particles \[m\] (scenes call it `step`).
    pub spacing: f32,
    /// Rest position of the body's particle (0, 0, 0) \[m\].
    pub origin: Vec3,
    /// The body's own springs and interior mass ρ·p³, where they differ from the scene's
    /// ([`Params::material`], [`Params::interior_mass`]); None: the scene's.
    pub own: Option<(Material, f32)>,
    /// The mesh voxelised into the box; None: the whole box.
    pub shape: Option<Arc<Shape>>,
}

impl Body {
    /// The z of the first particle of the body's row (x, y) (body coordinates) and one
    /// past its last: the whole row in a box, empty past its y; a shape's own span.
    pub fn row_span(&self, x: usize, y: usize) -> std::ops::Range<usize> {
        match &self.shape {
            _ if y >= self.dims[1] => 0..0,
            Some(shape) => shape.row_span(x, y),
            None => 0..self.dims[2],
        }
    }

    /// Size of the box \[m\]: (L, h, l).
    pub fn size(&self) -> Vec3 {
        Vec3::new(
            (self.dims[0] - 1) as f32,
            (self.dims[1] - 1) as f32,
            (self.dims[2] - 1) as f32,
        ) * self.spacing
    }

    /// The body's volume \[m³\]: its cells times p³, an axis one particle thick counted as
    /// one spacing (the thickness its particles' shares stand for); a shape's cells count
    /// by their inside fractions.
    pub fn volume(&self) -> f64 {
        if let Some(shape) = &self.shape {
            return shape.volume();
        }
        let p = f64::from(self.spacing);
        self.dims
            .iter()
            .map(|&n| if n > 1 { (n - 1) as f64 * p } else { p })
            .product()
    }

    /// Its particles (the grid points of its shape).
    pub fn len(&self) -> usize {
        match &self.shape {
            Some(shape) => shape.particles(),
            None => self.dims.iter().product(),
        }
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The fraction of the body's cell with lowest corner `c` (body coordinates) that
    /// holds material: 1 in a box, the inside fraction in a shape, 0 beyond the grid.
    pub fn cell_fraction(&self, c: [i64; 3]) -> f32 {
        match &self.shape {
            Some(shape) => shape.fraction(c),
            None => {
                let inside = (0..3).all(|a| c[a] >= 0 && c[a] + 1 < self.dims[a] as i64);
                if inside { 1.0 } else { 0.0 }
            }
        }
    }
}

/// Grid dimensions and geometry of a lattice; everything else is derived from it.
///
/// # Decision: several objects in one grid
///
/// A scene's objects ([`Body`]) lie side by side along x in one grid, each in its own
/// x-slabs, padded in y and z to the largest object: grid positions outside every body
/// are *absent* particles ([`crate::state::flags::ABSENT`]: no springs, no mass, held
/// still, never drawn, in no piece). Springs never join two bodies ([`Lattice::neighbour`]
/// stays inside one), so the step, the cut, the pieces and the GPU keep the one row
/// layout they are fast on, and each body keeps its own spacing, origin and material
/// (the step takes one spring table per body). The price is the padding: objects of very
/// different cross-sections waste grid positions (`sectio info` says how many).
#[derive(Clone, Debug, PartialEq)]
pub struct Lattice {
    /// Particles along x, y, z.
    pub dims: [usize; 3],
    /// The smallest spacing p of any body \[m\] (scenes call it `object.step`); bounds of
    /// motion and of the cut's reach are taken in it.
    pub spacing: f32,
    /// Rest position of the first body's particle (0, 0, 0) \[m\].
    pub origin: Vec3,
    bodies: Vec<Body>,
}

impl Lattice {
    /// One box of `dims` particles.
    pub fn new(dims: [usize; 3], spacing: f32, origin: Vec3) -> Self {
        Lattice {
            dims,
            spacing,
            origin,
            bodies: vec![Body {
                slabs: 0..dims[0],
                dims,
                spacing,
                origin,
                own: None,
                shape: None,
            }],
        }
    }

    /// Several boxes, each `(dims, spacing, origin)`, side by side in one grid (type
    /// docs). Panics with no body or more than [`MAX_BODIES`].
    pub fn of_bodies(boxes: &[([usize; 3], f32, Vec3)]) -> Self {
        assert!(
            (1..=MAX_BODIES).contains(&boxes.len()),
            "a lattice holds 1 to {MAX_BODIES} bodies"
        );
        let mut bodies = Vec::with_capacity(boxes.len());
        let mut slab = 0;
        for &(dims, spacing, origin) in boxes {
            bodies.push(Body {
                slabs: slab..slab + dims[0],
                dims,
                spacing,
                origin,
                own: None,
                shape: None,
            });
            slab += dims[0];
        }
        let ny = boxes.iter().map(|b| b.0[1]).max().unwrap_or(0);
        let nz = boxes.iter().map(|b| b.0[2]).max().unwrap_or(0);
        let spacing = boxes.iter().map(|b| b.1).fold(f32::INFINITY, f32::min);
        Lattice {
            dims: [slab, ny, nz],
            spacing,
            origin: boxes[0].2,
            bodies,
        }
    }

    /// The largest spacing of any body \[m\]: the bounds of a sound step (how long a spring
    /// may get, how far a particle may travel) are taken in it, so that a coarse body is
    /// not taken for a blown-up one.
    pub fn largest_spacing(&self) -> f32 {
        self.bodies.iter().map(|b| b.spacing).fold(0.0, f32::max)
    }

    /// The objects, in grid order.
    pub fn bodies(&self) -> &[Body] {
        &self.bodies
    }

    /// Make body `k` the shape `shape` (its grid: the same dims, spacing and origin).
    pub fn set_shape(&mut self, k: usize, shape: Arc<Shape>) {
        let b = &self.bodies[k];
        assert_eq!(b.dims, shape.dims, "a shape fills its body's grid");
        self.bodies[k].shape = Some(shape);
    }

    /// Give body `k` its own springs and interior mass ρ·p³ (see [`Body::own`]).
    pub fn set_own_material(&mut self, k: usize, material: Material, interior_mass: f32) {
        self.bodies[k].own = Some((material, interior_mass));
    }

    /// The parameters body `k` moves with: the scene's, with the body's own material and
    /// interior mass where it has them.
    pub fn body_params(&self, k: usize, params: &Params) -> Params {
        let mut p = *params;
        if let Some((material, mass)) = self.bodies[k].own {
            p.material = material;
            p.interior_mass = mass;
        }
        p
    }

    /// The largest stable integration of all bodies ([`Params::stability`]) \[s\].
    pub fn stable_h(&self, params: &Params) -> f32 {
        (0..self.bodies.len())
            .map(|k| self.body_params(k, params).stability().max_h)
            .fold(f32::INFINITY, f32::min)
    }

    /// The largest rate air drag may damp a particle's velocity at [1/s]: drag over the
    /// mass of the lightest particle a box has (a corner, an eighth of the lightest
    /// body's interior mass), which the stability estimate allows for. Drag acts per
    /// particle whatever its mass, so a shape's lighter particles (cells the surface only
    /// grazes) feel it at this rate, not more: the explicit step stays inside its
    /// estimate, and every box moves exactly as before.
    pub fn max_drag_rate(&self, params: &Params) -> f32 {
        let lightest = (0..self.bodies.len())
            .map(|k| self.body_params(k, params).interior_mass)
            .fold(f32::INFINITY, f32::min);
        // The corner's own expression, drag · (1 / (M / 8)), so that a box's corner gets
        // exactly its old rate and every other particle no more (rounding is monotone).
        params.world.drag * (1.0 / (lightest * 0.125))
    }

    /// The smallest [`Params::auto_dt`] of all bodies \[s\].
    pub fn auto_dt(&self, params: &Params) -> f32 {
        self.bodies
            .iter()
            .enumerate()
            .map(|(k, b)| self.body_params(k, params).auto_dt(b.spacing))
            .fold(f32::INFINITY, f32::min)
    }

    /// With `solver.auto_dt`, set dt to [`Lattice::auto_dt`]; call after changing a
    /// material, a mass, the world or the integrations.
    pub fn follow_auto_dt(&self, params: &mut Params) {
        if params.solver.auto_dt {
            params.solver.dt = self.auto_dt(params);
        }
    }

    /// The body that holds x-slab `ix`.
    pub fn body_of_slab(&self, ix: usize) -> usize {
        self.bodies.partition_point(|b| b.slabs.end <= ix)
    }

    /// The body of particle `i` and its coordinates in that body, or None for an absent
    /// particle (a grid position outside every body).
    pub fn body_coords(&self, i: usize) -> Option<(usize, [usize; 3])> {
        let [x, y, z] = self.coords(i);
        let k = self.body_of_slab(x);
        let b = &self.bodies[k];
        let c = [x - b.slabs.start, y, z];
        let present =
            y < b.dims[1] && z < b.dims[2] && b.shape.as_ref().is_none_or(|s| s.is_present(c));
        present.then_some((k, c))
    }

    /// The indices of body `k`'s particles: the places of its slabs that hold one.
    pub fn body_particles(&self, k: usize) -> impl Iterator<Item = usize> + '_ {
        let per_slab = self.dims[1] * self.dims[2];
        let slabs = &self.bodies[k].slabs;
        (slabs.start * per_slab..slabs.end * per_slab).filter(|&i| self.body_coords(i).is_some())
    }

    /// Whether particle `i` is material inside its body's surface: every particle of a
    /// box, those of a shape inside its mesh (the others are corners of the cells the
    /// mesh's surface crosses: material, but outside the surface drawn).
    pub fn is_inside(&self, i: usize) -> bool {
        self.body_coords(i)
            .is_some_and(|(k, c)| self.bodies[k].shape.as_ref().is_none_or(|s| s.is_inside(c)))
    }

    /// Whether particle `i` lies on its body's outer layer at rest: on a face of a box,
    /// outside a shape's mesh or next to such a particle or to no particle.
    pub fn on_outside(&self, i: usize) -> bool {
        let Some((k, c)) = self.body_coords(i) else {
            return false;
        };
        let b = &self.bodies[k];
        if (0..3).any(|a| c[a] == 0 || c[a] + 1 == b.dims[a]) {
            return true;
        }
        match &b.shape {
            None => false,
            Some(s) => {
                !s.is_inside(c)
                    || (0..6).any(|bit| {
                        let mut n = c;
                        for a in 0..3 {
                            n[a] = (n[a] as i32 + OFFSETS[bit][a]) as usize;
                        }
                        !s.is_inside(n)
                    })
            }
        }
    }

    /// Where a shape's surface crosses the diagonal from corner 0 to corner 7 of the cell
    /// whose lowest corner is particle `i` (from corner 0), if it runs from inside to
    /// outside (`crate::shape`).
    pub fn outer_diagonal(&self, i: usize) -> Option<f32> {
        let (k, c) = self.body_coords(i)?;
        self.bodies[k].shape.as_ref()?.diagonal(c)
    }

    /// Where the shape's surface crosses the spring from particle `lo` along bit `bit`
    /// (toward a higher index), for a spring from a particle inside a shape's mesh to one
    /// outside it (`crate::shape`).
    pub fn outer_crossing(&self, lo: usize, bit: usize) -> Option<&Crossing> {
        let (k, c) = self.body_coords(lo)?;
        self.bodies[k].shape.as_ref()?.crossing(c, bit)
    }

    /// True where the grid position holds no particle of any body.
    pub fn is_absent(&self, i: usize) -> bool {
        self.body_coords(i).is_none()
    }

    /// Particles that belong to a body (the grid's positions less the absent ones).
    pub fn present(&self) -> usize {
        self.bodies.iter().map(Body::len).sum()
    }

    /// Number of grid positions N = nx·ny·nz (absent ones included).
    pub fn len(&self) -> usize {
        self.dims[0] * self.dims[1] * self.dims[2]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Particles per row (z is the contiguous axis).
    pub fn row_len(&self) -> usize {
        self.dims[2]
    }

    /// Number of rows (ix, iy).
    pub fn rows(&self) -> usize {
        self.dims[0] * self.dims[1]
    }

    /// The corners of the box that holds every body at rest \[m\].
    pub fn rest_bounds(&self) -> (Vec3, Vec3) {
        self.bodies.iter().fold(
            (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
            |(lo, hi), b| (lo.min(b.origin), hi.max(b.origin + b.size())),
        )
    }

    /// Size of the first body \[m\]: (L, h, l).
    pub fn size(&self) -> Vec3 {
        self.bodies[0].size()
    }

    pub fn index(&self, c: [usize; 3]) -> usize {
        (c[0] * self.dims[1] + c[1]) * self.dims[2] + c[2]
    }

    pub fn coords(&self, i: usize) -> [usize; 3] {
        let nz = self.dims[2];
        let ny = self.dims[1];
        [i / (ny * nz), (i / nz) % ny, i % nz]
    }

    /// Index difference to the neighbour through bit `b` (may be negative).
    pub fn index_offset(&self, b: usize) -> isize {
        let [ox, oy, oz] = OFFSETS[b];
        let (ny, nz) = (self.dims[1] as isize, self.dims[2] as isize);
        (ox as isize * ny + oy as isize) * nz + oz as isize
    }

    /// The neighbour of `i` through bit `b`, if it lies inside the same body.
    pub fn neighbour(&self, i: usize, b: usize) -> Option<usize> {
        let (k, c) = self.body_coords(i)?;
        self.neighbour_in(k, c, b)
    }

    /// [`Lattice::neighbour`] of body `k`'s particle at body coordinates `c`.
    fn neighbour_in(&self, k: usize, c: [usize; 3], b: usize) -> Option<usize> {
        let body = &self.bodies[k];
        let c = IVec3::from_array(c.map(|v| v as i32)) + IVec3::from_array(OFFSETS[b]);
        let d = IVec3::from_array(body.dims.map(|v| v as i32));
        if c.cmpge(IVec3::ZERO).all() && c.cmplt(d).all() {
            let x = c.x as usize + body.slabs.start;
            Some(self.index([x, c.y as usize, c.z as usize]))
        } else {
            None
        }
    }

    /// Rest position of particle `i` (its body's undeformed grid; an absent particle sits
    /// at the origin of the body whose slabs hold it, inside the room and inside that
    /// body's bounds, where it changes no bound anything takes).
    pub fn rest_position(&self, i: usize) -> Vec3 {
        match self.body_coords(i) {
            Some((k, [x, y, z])) => {
                let b = &self.bodies[k];
                b.origin + Vec3::new(x as f32, y as f32, z as f32) * b.spacing
            }
            None => self.bodies[self.body_of_slab(self.coords(i)[0])].origin,
        }
    }

    /// Rest length of bit `b`'s spring \[m\] at the smallest spacing; a body's own is
    /// `rest_factor(b) * body.spacing`.
    pub fn rest_length(&self, b: usize) -> f32 {
        rest_factor(b) * self.spacing
    }

    /// The particle's share of its body's cells: an eighth of each of the (up to eight)
    /// lattice cells it is a corner of, so 1 inside, ½ on a face, ¼ on an edge, ⅛ at a
    /// corner, 0 for an absent particle. The shares of all particles add up to the number
    /// of cells, so lumped masses ρ·p³·share add up to ρ times the bodies' volume.
    pub fn cell_share(&self, i: usize) -> f32 {
        let Some((k, c)) = self.body_coords(i) else {
            return 0.0;
        };
        let body = &self.bodies[k];
        if body.shape.is_some() {
            let c = c.map(|v| v as i64);
            let cells: f32 = (0..8)
                .map(|n| {
                    let cell = std::array::from_fn(|a| c[a] - ((n >> a) & 1) as i64);
                    body.cell_fraction(cell)
                })
                .sum();
            return cells / 8.0;
        }
        let dims = body.dims;
        (0..3).map(|a| axis_cover(c[a], dims[a])).product()
    }

    /// Spring (`i`, `b`)'s share of the cells it borders: the count of existing cells
    /// around it over the count inside the body (4 around a structural edge, 2 beside a
    /// shear diagonal, 8 along a bend spring's two edges).
    ///
    /// The cells around a spring are those along the axes it does not move along, so the
    /// share is the product of [`axis_cover`] over those axes, the same at both ends.
    /// Each cell then holds exactly the springs of a cell inside the body, and a strain
    /// stores the same energy in every cell: a bar is as stiff as its cross-section,
    /// however thin (module docs of `params.rs`).
    pub fn spring_share(&self, i: usize, b: usize) -> f32 {
        match self.body_coords(i) {
            Some((k, c)) => self.spring_share_in(k, c, b),
            None => 0.0,
        }
    }

    /// The shares of particle `i`'s springs of the even bits 0, 2, …, 22
    /// ([`Lattice::spring_share`]), its coordinates decoded once.
    pub fn even_spring_shares(&self, i: usize) -> [f32; 12] {
        match self.body_coords(i) {
            Some((k, c)) => std::array::from_fn(|e| self.spring_share_in(k, c, 2 * e)),
            None => [0.0; 12],
        }
    }

    /// [`Lattice::spring_share`] of body `k`'s particle at body coordinates `c`.
    fn spring_share_in(&self, k: usize, c: [usize; 3], b: usize) -> f32 {
        let body = &self.bodies[k];
        if body.shape.is_some() {
            return shape_spring_share(body, c, b);
        }
        let dims = body.dims;
        (0..3)
            .filter(|&a| OFFSETS[b][a] == 0)
            .map(|a| axis_cover(c[a], dims[a]))
            .product()
    }

    /// The bodies' volume \[m³\] ([`Body::volume`]).
    pub fn volume(&self) -> f64 {
        self.bodies.iter().map(Body::volume).sum()
    }

    /// Mask with every spring whose neighbour exists (the uncut lattice); in a shape,
    /// every spring that borders a cell with material.
    pub fn full_mask(&self, i: usize) -> u32 {
        let Some((k, c)) = self.body_coords(i) else {
            return 0;
        };
        let shaped = self.bodies[k].shape.is_some();
        (0..BITS).fold(0u32, |m, b| {
            let exists = self.neighbour_in(k, c, b).is_some()
                && (!shaped || self.spring_share_in(k, c, b) > 0.0);
            m | (u32::from(exists) << b)
        })
    }
}

/// Spring (`c`, `b`)'s share in a shape: the mean fraction of the cells along its unit
/// edges (4 around a structural edge, 2 beside a shear diagonal); for a bend spring the
/// smaller of its two edges' means, so that it is never stiffer than the cells at either
/// end can carry (in a box the two are equal).
fn shape_spring_share(body: &Body, c: [usize; 3], b: usize) -> f32 {
    let o = IVec3::from_array(OFFSETS[b]);
    let steps = o.abs().max_element();
    let unit = o / steps;
    let free: Vec<usize> = (0..3).filter(|&a| OFFSETS[b][a] == 0).collect();
    let mut least = f32::INFINITY;
    for s in 0..steps {
        let from = IVec3::from_array(c.map(|v| v as i32)) + unit * s;
        // The cells holding both ends of the unit edge: the edge's lower corner on its
        // axes, either side on the free ones.
        let low = from.min(from + unit);
        let (mut sum, mut count) = (0.0, 0);
        for n in 0..(1 << free.len()) {
            let mut cell = low;
            for (q, &a) in free.iter().enumerate() {
                cell[a] -= (n >> q) & 1;
            }
            sum += body.cell_fraction(cell.to_array().map(i64::from));
            count += 1;
        }
        least = least.min(sum / count as f32);
    }
    least
}

/// The fraction of the cells on both sides of coordinate `c` (of `n` along one axis)
/// that lie inside the body: ½ for each side with a cell, so 1 inside and ½ on a face.
/// An axis one particle thick has no cells along it; its particles stand for one whole
/// spacing, 1.
pub fn axis_cover(c: usize, n: usize) -> f32 {
    if n <= 1 {
        return 1.0;
    }
    let below = if c > 0 { 0.5 } else { 0.0 };
    let above = if c + 1 < n { 0.5 } else { 0.0 };
    below + above
}

/// Mask of the bits of one spring kind.
pub const fn kind_bits(kind: SpringKind) -> u32 {
    match kind {
        SpringKind::Structural => 0x0000_003f,
        SpringKind::Shear => 0x0003_ffc0,
        SpringKind::Bend => 0x00fc_0000,
    }
}

/// Alive springs by kind, each spring counted once.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize)]
pub struct SpringCounts {
    pub structural: u64,
    pub shear: u64,
    pub bend: u64,
}

impl SpringCounts {
    pub fn total(&self) -> u64 {
        self.structural + self.shear + self.bend
    }

    /// Counts of a set of masks (each spring appears as two bits, so halve).
    pub fn of_masks(masks: &[u32]) -> Self {
        let mut bits = [0u64; 3];
        for &m in masks {
            for kind in SpringKind::ALL {
                bits[kind as usize] += u64::from((m & kind_bits(kind)).count_ones());
            }
        }
        SpringCounts {
            structural: bits[0] / 2,
            shear: bits[1] / 2,
            bend: bits[2] / 2,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets_pair_up() {
        for b in 0..BITS {
            let o = OFFSETS[b];
            let p = OFFSETS[b ^ 1];
            assert_eq!([-o[0], -o[1], -o[2]], p, "bit {b}");
            assert_eq!(kind_of_bit(b), kind_of_bit(b ^ 1));
        }
        assert_eq!(kind_bits(SpringKind::Structural).count_ones(), 6);
        assert_eq!(kind_bits(SpringKind::Shear).count_ones(), 12);
        assert_eq!(kind_bits(SpringKind::Bend).count_ones(), 6);
    }

    /// The cells (lower corner) a spring borders, counted one by one: those that contain
    /// both ends of one of its unit edges (a bend spring has two).
    fn cells_bordering(l: &Lattice, i: usize, b: usize) -> (usize, usize) {
        let c = IVec3::from_array(l.coords(i).map(|v| v as i32));
        let o = IVec3::from_array(OFFSETS[b]);
        let dims = IVec3::from_array(l.dims.map(|v| v as i32));
        let steps = o.abs().max_element(); // 2 for a bend spring
        let unit = o / steps;
        let (mut inside, mut all) = (0, 0);
        for s in 0..steps {
            let from = c + unit * s;
            let to = from + unit;
            for dx in -1..=0 {
                for dy in -1..=0 {
                    for dz in -1..=0 {
                        let cell = from + IVec3::new(dx, dy, dz);
                        let holds = |p: IVec3| {
                            let d = p - cell;
                            d.cmpge(IVec3::ZERO).all() && d.cmple(IVec3::ONE).all()
                        };
                        if holds(from) && holds(to) {
                            all += 1;
                            let real = cell.cmpge(IVec3::ZERO).all()
                                && (cell + IVec3::ONE).cmplt(dims).all();
                            inside += usize::from(real);
                        }
                    }
                }
            }
        }
        (inside, all)
    }

    #[test]
    fn shares_match_a_count_of_the_cells() {
        let l = Lattice::new([4, 3, 5], 0.1, Vec3::ZERO);
        for i in 0..l.len() {
            for b in 0..BITS {
                if l.neighbour(i, b).is_some() {
                    let (inside, all) = cells_bordering(&l, i, b);
                    assert_eq!(all, [4, 2, 8][kind_of_bit(b) as usize]);
                    let want = inside as f32 / all as f32;
                    assert_eq!(l.spring_share(i, b), want, "particle {i} bit {b}");
                }
            }
        }
        let total: f32 = (0..l.len()).map(|i| l.cell_share(i)).sum();
        assert_eq!(total, (3 * 2 * 4) as f32);
        assert!((l.volume() / 24e-3 - 1.0).abs() < 1e-6);
    }

    #[test]
    fn index_round_trips_and_offsets_match() {
        let l = Lattice::new([4, 3, 5], 0.1, Vec3::ZERO);
        for i in 0..l.len() {
            assert_eq!(l.index(l.coords(i)), i);
            for b in 0..BITS {
                if let Some(j) = l.neighbour(i, b) {
                    assert_eq!(j as isize - i as isize, l.index_offset(b));
                    assert_eq!(l.neighbour(j, b ^ 1), Some(i));
                }
            }
        }
    }
}
