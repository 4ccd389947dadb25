//! Simulation state as struct-of-arrays.
//!
//! Per particle the state holds position and velocity (6 × f32, one array per component so
//! that a row of particles is contiguous for SIMD), the alive mask (u32), flags (u8) and the
//! piece id (u32): 33 bytes. The stepper's back buffer adds 24 more, 57 bytes in all (see
//! [`State::bytes_per_particle`]). Mass is uniform and rest positions are the grid, so
//! neither is stored.

use glam::Vec3;

use crate::lattice::{BITS, Lattice};

/// Three component arrays of the same length.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Vec3s {
    pub x: Vec<f32>,
    pub y: Vec<f32>,
    pub z: Vec<f32>,
}

impl Vec3s {
    pub fn zeros(n: usize) -> Self {
        Vec3s {
            x: vec![0.0; n],
            y: vec![0.0; n],
            z: vec![0.0; n],
        }
    }

    pub fn from_fn(n: usize, f: impl Fn(usize) -> Vec3) -> Self {
        let mut v = Vec3s::zeros(n);
        for i in 0..n {
            v.set(i, f(i));
        }
        v
    }

    pub fn len(&self) -> usize {
        self.x.len()
    }

    pub fn is_empty(&self) -> bool {
        self.x.is_empty()
    }

    pub fn get(&self, i: usize) -> Vec3 {
        Vec3::new(self.x[i], self.y[i], self.z[i])
    }

    pub fn set(&mut self, i: usize, v: Vec3) {
        self.x[i] = v.x;
        self.y[i] = v.y;
        self.z[i] = v.z;
    }

    pub fn iter(&self) -> impl Iterator<Item = Vec3> + '_ {
        (0..self.len()).map(|i| self.get(i))
    }

    /// The smallest box holding every point, as (min, max); None when there are none.
    pub fn bounds(&self) -> Option<(Vec3, Vec3)> {
        let mut points = self.iter();
        let first = points.next()?;
        Some(points.fold((first, first), |(lo, hi), p| (lo.min(p), hi.max(p))))
    }
}

/// Per-particle flag bits: physics only (the viewer keeps its selection itself).
pub mod flags {
    /// Held in place: position fixed, velocity zero.
    pub const PINNED: u8 = 1;
}

/// Bounds of one row of particles after a step, used by the cut's bounding volume.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RowBounds {
    pub min: Vec3,
    pub max: Vec3,
}

/// The dynamic state of a lattice.
#[derive(Clone, Debug)]
pub struct State {
    pub pos: Vec3s,
    pub vel: Vec3s,
    /// Bit b set: the spring to `OFFSETS[b]` exists and is not cut.
    pub alive: Vec<u32>,
    pub flags: Vec<u8>,
    /// Piece (connected component) id of every particle; see `pieces.rs`.
    pub piece: Vec<u32>,
    /// Simulated time [s].
    pub time: f64,
    /// Simulation steps taken.
    pub steps: u64,
    /// Axis-aligned bounds of each row (ix, iy) of particles.
    pub row_bounds: Vec<RowBounds>,
    /// An upper bound of the length of every alive spring [m]; the cut's reach.
    pub reach: f32,
}

impl State {
    /// The lattice at rest: particles on the grid, still, every spring alive.
    pub fn at_rest(lattice: &Lattice) -> Self {
        let n = lattice.len();
        let mut s = State {
            pos: Vec3s::from_fn(n, |i| lattice.rest_position(i)),
            vel: Vec3s::zeros(n),
            alive: (0..n).map(|i| lattice.full_mask(i)).collect(),
            flags: vec![0; n],
            piece: vec![0; n],
            time: 0.0,
            steps: 0,
            row_bounds: Vec::new(),
            reach: 0.0,
        };
        s.refresh_bounds(lattice);
        s
    }

    pub fn len(&self) -> usize {
        self.pos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Bytes of state per particle, the stepper's back buffer included.
    pub const fn bytes_per_particle() -> usize {
        2 * 6 * 4 + 4 + 1 + 4
    }

    /// Recompute the row bounds and the spring reach from scratch. The step keeps them up
    /// to date; call this after moving particles by hand.
    pub fn refresh_bounds(&mut self, lattice: &Lattice) {
        let nz = lattice.row_len();
        self.row_bounds = (0..lattice.rows())
            .map(|r| {
                let mut b = RowBounds {
                    min: Vec3::splat(f32::INFINITY),
                    max: Vec3::splat(f32::NEG_INFINITY),
                };
                for i in r * nz..(r + 1) * nz {
                    let p = self.pos.get(i);
                    b.min = b.min.min(p);
                    b.max = b.max.max(p);
                }
                b
            })
            .collect();
        let mut reach = 0.0f32;
        for i in 0..self.len() {
            let m = self.alive[i];
            for b in 0..BITS {
                if m & (1 << b) != 0 {
                    let j = (i as isize + lattice.index_offset(b)) as usize;
                    reach = reach.max(self.pos.get(i).distance(self.pos.get(j)));
                }
            }
        }
        self.reach = reach;
    }

    pub fn is_pinned(&self, i: usize) -> bool {
        self.flags[i] & flags::PINNED != 0
    }

    /// True if every position and velocity is finite.
    pub fn is_finite(&self) -> bool {
        [
            &self.pos.x,
            &self.pos.y,
            &self.pos.z,
            &self.vel.x,
            &self.vel.y,
            &self.vel.z,
        ]
        .iter()
        .all(|a| a.iter().all(|v| v.is_finite()))
    }

    /// ½·m·Σv² [J], summed in f64 so that it stays finite for any finite state.
    pub fn kinetic_energy(&self, particle_mass: f32) -> f64 {
        0.5 * f64::from(particle_mass) * (0..self.len()).map(|i| self.speed2(i)).sum::<f64>()
    }

    /// The largest speed [m/s], in f64 for the same reason.
    pub fn max_speed(&self) -> f64 {
        (0..self.len())
            .map(|i| self.speed2(i))
            .fold(0.0, f64::max)
            .sqrt()
    }

    fn speed2(&self, i: usize) -> f64 {
        let v = self.vel.get(i).as_dvec3();
        v.length_squared()
    }
}
