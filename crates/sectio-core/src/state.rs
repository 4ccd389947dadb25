//! Simulation state as struct-of-arrays.
//!
//! Per particle the state holds position and velocity (6 × f32, one array per component so
//! that a row of particles is contiguous for SIMD), the alive mask (u32), flags (u8), the
//! piece id (u32), its mass and the mass's reciprocal (2 × f32) and the cell shares of its
//! 12 springs (12 × u8, [`SpringShares`]): 53 bytes. The stepper's back buffer adds 24
//! more, 77 bytes in all (see [`State::bytes_per_particle`]). Rest positions are the
//! grid, so they are not stored.
//!
//! # Decision: lumped masses and spring shares in the state
//!
//! A particle's mass is its share of the cells around it ([`Lattice::cell_share`]) times
//! ρ·p³, and a spring's constants are scaled by its share of the cells it borders
//! ([`Lattice::spring_share`]), so that a body weighs ρ·V and a thin bar is as stiff as
//! its cross-section. Both live here, per particle, rather than being recomputed from the
//! grid in the kernels: a shape that is not a box (or a cell cut in part) gives other
//! shares, and the kernels stay the same. The shares are bytes in units of 1/128 (box
//! shares, 1, ½ and ¼, are exact), one array per even bit so that the spring loop reads
//! them as a contiguous run.

use glam::Vec3;
use rayon::prelude::*;

use crate::lattice::{BITS, Lattice};

/// Each spring's share of the cells it borders, stored once per spring: per particle for
/// its 12 springs with an even bit (those that point to a later row; the odd bit `b` of
/// particle i is the even bit `b ^ 1` of its neighbour), in units of 1/[`SpringShares::ONE`].
#[derive(Clone, Debug, PartialEq)]
pub struct SpringShares {
    n: usize,
    /// `units[(b / 2) * n + i]`: the share of spring (i, b), b even.
    units: Vec<u8>,
}

impl SpringShares {
    /// The unit count of a whole share (a spring inside the body).
    pub const ONE: u8 = 128;

    /// A share as a factor: units / 128, exact in f32.
    #[inline]
    pub fn factor(units: u8) -> f32 {
        f32::from(units) * (1.0 / Self::ONE as f32)
    }

    /// Every spring whole: the plain lattice, as the peers' model has it.
    pub fn whole(n: usize) -> Self {
        SpringShares {
            n,
            units: vec![Self::ONE; 12 * n],
        }
    }

    /// Shares from their units, `units[(b / 2) * n + i]` for spring (i, b), b even.
    pub(crate) fn from_units(n: usize, units: Vec<u8>) -> Self {
        assert_eq!(units.len(), 12 * n, "twelve shares per particle");
        SpringShares { n, units }
    }

    /// The shares of a lattice's springs ([`Lattice::spring_share`]).
    pub fn of_lattice(lattice: &Lattice) -> Self {
        const CHUNK: usize = 4096;
        let n = lattice.len();
        let mut units = vec![0u8; 12 * n];
        // Runs of particles in parallel, each particle's coordinates decoded once: run c
        // writes its stretch of each bit's plane.
        let mut runs: Vec<Vec<&mut [u8]>> = (0..n.div_ceil(CHUNK)).map(|_| Vec::new()).collect();
        for plane in units.chunks_exact_mut(n.max(1)) {
            for (run, stretch) in runs.iter_mut().zip(plane.chunks_mut(CHUNK)) {
                run.push(stretch);
            }
        }
        runs.into_par_iter()
            .enumerate()
            .for_each(|(c, mut planes)| {
                for k in 0..planes[0].len() {
                    let shares = lattice.even_spring_shares(c * CHUNK + k);
                    for (plane, share) in planes.iter_mut().zip(shares) {
                        plane[k] = Self::units_of(share);
                    }
                }
            });
        SpringShares { n, units }
    }

    /// A share as units: rounded down, never stiffer than its cells (a box's shares are
    /// exact); a spring that exists keeps at least one unit.
    fn units_of(share: f32) -> u8 {
        let least = if share > 0.0 { 1.0 } else { 0.0 };
        (share * f32::from(Self::ONE)).floor().max(least) as u8
    }

    /// The shares of the springs of even bit `b` of every particle, in particle order.
    #[inline]
    pub fn of_bit(&self, b: usize) -> &[u8] {
        debug_assert!(b.is_multiple_of(2), "shares are stored per even bit");
        let e = b / 2;
        &self.units[e * self.n..(e + 1) * self.n]
    }

    /// The share of spring (i, b) for an even bit `b`, as a factor.
    pub fn get(&self, i: usize, b: usize) -> f32 {
        Self::factor(self.of_bit(b)[i])
    }

    /// Per particle three words of four shares each (even bits 0, 2, 4, 6 in the first,
    /// low byte first): the layout the GPU kernels read.
    pub fn packed_words(&self) -> Vec<u32> {
        let mut words = vec![0u32; 3 * self.n];
        for e in 0..12 {
            for (i, &u) in self.of_bit(2 * e).iter().enumerate() {
                words[3 * i + e / 4] |= u32::from(u) << (8 * (e % 4));
            }
        }
        words
    }
}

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
    /// No particle here: a grid position outside every body ([`crate::Lattice`]'s docs).
    /// Absent particles have no springs and no mass, are held where they are, and belong
    /// to no piece ([`crate::pieces::NO_PIECE`]); nothing draws or writes them.
    pub const ABSENT: u8 = 2;
    /// Either of the above: the step keeps the particle where it is.
    pub const HELD: u8 = PINNED | ABSENT;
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
    /// Simulated time \[s\].
    pub time: f64,
    /// Simulation steps taken.
    pub steps: u64,
    /// Axis-aligned bounds of each row (ix, iy) of particles.
    pub row_bounds: Vec<RowBounds>,
    /// An upper bound of the length of every alive spring \[m\]; the cut's reach.
    pub reach: f32,
    /// Each particle's mass [kg] and its reciprocal, kept together ([`State::set_masses`]).
    pub(crate) mass: Vec<f32>,
    pub(crate) inv_mass: Vec<f32>,
    /// Each spring's share of the cells it borders: its constants are the material's
    /// times this share.
    pub shares: SpringShares,
}

impl State {
    /// The body at rest: particles on the grid, still, every spring alive; each particle
    /// weighs `interior_mass` (ρ·p³) times its share of the cells, and each spring has
    /// its share of the cells it borders (module docs).
    pub fn at_rest(lattice: &Lattice, interior_mass: f32) -> Self {
        Self::of_bodies(lattice, &vec![interior_mass; lattice.bodies().len()])
    }

    /// [`State::at_rest`] with each body's own interior mass ρ·p³ (one per body).
    pub fn of_bodies(lattice: &Lattice, interior_masses: &[f32]) -> Self {
        assert_eq!(
            interior_masses.len(),
            lattice.bodies().len(),
            "one mass per body"
        );
        let mut s = Self::uniform(lattice, interior_masses[0]);
        s.set_masses(
            (0..lattice.len())
                .map(|i| match lattice.body_coords(i) {
                    Some((k, _)) => interior_masses[k] * lattice.cell_share(i),
                    None => 0.0,
                })
                .collect(),
        );
        s.shares = SpringShares::of_lattice(lattice);
        s
    }

    /// The plain lattice at rest, as the peers model it: every particle of mass `mass`,
    /// every spring with the material's whole constants, on the faces too.
    pub fn uniform(lattice: &Lattice, mass: f32) -> Self {
        let n = lattice.len();
        let mut s = State {
            pos: Vec3s::from_fn(n, |i| lattice.rest_position(i)),
            vel: Vec3s::zeros(n),
            alive: (0..n)
                .into_par_iter()
                .map(|i| lattice.full_mask(i))
                .collect(),
            flags: (0..n)
                .map(|i| {
                    if lattice.is_absent(i) {
                        flags::ABSENT
                    } else {
                        0
                    }
                })
                .collect(),
            piece: vec![0; n],
            time: 0.0,
            steps: 0,
            row_bounds: Vec::new(),
            reach: 0.0,
            mass: Vec::new(),
            inv_mass: Vec::new(),
            shares: SpringShares::whole(n),
        };
        s.set_masses(
            (0..n)
                .map(|i| if lattice.is_absent(i) { 0.0 } else { mass })
                .collect(),
        );
        s.refresh_bounds(lattice);
        s
    }

    /// Each particle's mass \[kg\].
    pub fn mass(&self) -> &[f32] {
        &self.mass
    }

    /// Each particle's 1 / mass [1/kg], as the step uses it.
    pub fn inv_mass(&self) -> &[f32] {
        &self.inv_mass
    }

    /// Give the particles these masses (one per particle, each positive and finite; 0
    /// for an absent particle, whose reciprocal is then 0 too).
    pub fn set_masses(&mut self, mass: Vec<f32>) {
        assert_eq!(mass.len(), self.len(), "one mass per particle");
        let absent = |i: usize| self.flags[i] & flags::ABSENT != 0;
        assert!(
            mass.iter()
                .enumerate()
                .all(|(i, m)| m.is_finite() && (*m > 0.0 || (*m == 0.0 && absent(i)))),
            "masses must be positive and finite (0 only where no particle is)"
        );
        self.inv_mass = mass
            .iter()
            .map(|&m| if m > 0.0 { 1.0 / m } else { 0.0 })
            .collect();
        self.mass = mass;
    }

    /// The sum of the masses \[kg\], in f64.
    pub fn total_mass(&self) -> f64 {
        self.mass.iter().map(|&m| f64::from(m)).sum()
    }

    pub fn len(&self) -> usize {
        self.pos.len()
    }

    pub fn is_empty(&self) -> bool {
        self.pos.is_empty()
    }

    /// Bytes of state per particle, the stepper's back buffer included.
    pub const fn bytes_per_particle() -> usize {
        2 * 6 * 4 + 4 + 1 + 4 + 2 * 4 + 12
    }

    /// Recompute the row bounds and the spring reach from scratch. The step keeps them up
    /// to date; call this after moving particles by hand.
    pub fn refresh_bounds(&mut self, lattice: &Lattice) {
        let nz = lattice.row_len();
        self.row_bounds = (0..lattice.rows())
            .into_par_iter()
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
        let offsets: [isize; BITS] = std::array::from_fn(|b| lattice.index_offset(b));
        self.reach = (0..self.len())
            .into_par_iter()
            .map(|i| {
                let m = self.alive[i];
                (0..BITS)
                    .filter(|b| m & (1 << b) != 0)
                    .map(|b| {
                        let j = (i as isize + offsets[b]) as usize;
                        self.pos.get(i).distance(self.pos.get(j))
                    })
                    .fold(0.0f32, f32::max)
            })
            .reduce(|| 0.0, f32::max);
    }

    pub fn is_pinned(&self, i: usize) -> bool {
        self.flags[i] & flags::PINNED != 0
    }

    /// Pinned or absent: the step keeps the particle where it is.
    pub fn is_held(&self, i: usize) -> bool {
        self.flags[i] & flags::HELD != 0
    }

    /// A grid position with no particle ([`flags::ABSENT`]).
    pub fn is_absent(&self, i: usize) -> bool {
        self.flags[i] & flags::ABSENT != 0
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

    /// ½·Σ m·v² \[J\], summed in f64 so that it stays finite for any finite state.
    pub fn kinetic_energy(&self) -> f64 {
        0.5 * (0..self.len())
            .map(|i| f64::from(self.mass[i]) * self.speed2(i))
            .sum::<f64>()
    }

    /// Σ m·v [kg·m/s], in f64.
    pub fn momentum(&self) -> glam::DVec3 {
        (0..self.len())
            .map(|i| f64::from(self.mass[i]) * self.vel.get(i).as_dvec3())
            .sum()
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
