//! The lattice: a box of particles on a regular grid and its 24 spring directions.
//!
//! The grid *is* the topology. Particle `(ix, iy, iz)` has index `(ix * ny + iy) * nz + iz`
//! (z fastest, the same layout as `../shared/peers`), and its springs go to the neighbours at
//! the fixed offsets of [`OFFSETS`]. Bit `b` of a particle's alive mask is the spring to
//! `OFFSETS[b]`; bit `b ^ 1` is the opposite direction, so spring `(i, b)` is also spring
//! `(i + offset(b), b ^ 1)`, and the two bits are always set and cleared together.

use glam::{IVec3, Vec3};
use serde::Serialize;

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

/// Grid dimensions and geometry of a lattice; everything else is derived from it.
#[derive(Clone, Debug, PartialEq)]
pub struct Lattice {
    /// Particles along x, y, z.
    pub dims: [usize; 3],
    /// Spacing p between neighbouring particles [m] (scenes call it `object.step`).
    pub spacing: f32,
    /// Rest position of particle (0, 0, 0) [m].
    pub origin: Vec3,
}

impl Lattice {
    pub fn new(dims: [usize; 3], spacing: f32, origin: Vec3) -> Self {
        Lattice {
            dims,
            spacing,
            origin,
        }
    }

    /// Number of particles N = nx·ny·nz.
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

    /// Size of the box [m]: (L, h, l).
    pub fn size(&self) -> Vec3 {
        Vec3::new(
            (self.dims[0] - 1) as f32,
            (self.dims[1] - 1) as f32,
            (self.dims[2] - 1) as f32,
        ) * self.spacing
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

    /// The neighbour of `i` through bit `b`, if it lies inside the grid.
    pub fn neighbour(&self, i: usize, b: usize) -> Option<usize> {
        let c = IVec3::from_array(self.coords(i).map(|v| v as i32)) + IVec3::from_array(OFFSETS[b]);
        let d = IVec3::from_array(self.dims.map(|v| v as i32));
        if c.cmpge(IVec3::ZERO).all() && c.cmplt(d).all() {
            Some(self.index([c.x as usize, c.y as usize, c.z as usize]))
        } else {
            None
        }
    }

    /// Rest position of particle `i` (the undeformed grid).
    pub fn rest_position(&self, i: usize) -> Vec3 {
        let [x, y, z] = self.coords(i);
        self.origin + Vec3::new(x as f32, y as f32, z as f32) * self.spacing
    }

    /// Rest length of bit `b`'s spring [m].
    pub fn rest_length(&self, b: usize) -> f32 {
        rest_factor(b) * self.spacing
    }

    /// Mask with every spring whose neighbour exists (the uncut lattice).
    pub fn full_mask(&self, i: usize) -> u32 {
        (0..BITS).fold(0u32, |m, b| {
            if self.neighbour(i, b).is_some() {
                m | (1 << b)
            } else {
                m
            }
        })
    }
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
