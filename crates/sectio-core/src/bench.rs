//! The peers' benchmark model (`../shared/peers/common.py`), built with Sectio's types so
//! that `sectio bench` measures exactly the workload the Warp, Taichi and numpy peers run.
//!
//! n³ grid, spacing 0.05 m, 1 kg particles; k = 5000 / 2500 / 1000 N/m (structural, shear,
//! bend), damping 2 N·s/m on every spring, air drag 0.05 N·s/m, gravity, symplectic Euler at
//! dt = 1e-4 s; a room 0.2·p narrower than the body in x and z and 0.2·p lower at the top,
//! so every wall is hit from the first step (restitution 0.5, no friction); positions
//! jittered by ±0.1·p and velocities (0, −1, 0) ± 0.1 m/s; the springs crossing the plane
//! x = (n/2 − ½)·p cut for both ends in the lower half. The jitter comes from a SplitMix64
//! stream instead of numpy's generator: same distribution, different draws.

use glam::Vec3;

use crate::lattice::{Lattice, OFFSETS, break_spring};
use crate::params::{Integrator, Material, Params, Room, Solver, SpringParams, World};
use crate::state::State;

pub const PEER_SPACING: f32 = 0.05;
pub const PEER_DT: f32 = 1e-4;

/// A small deterministic generator (SplitMix64).
#[derive(Clone, Debug)]
pub struct SplitMix64(pub u64);

impl SplitMix64 {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [lo, hi).
    pub fn uniform(&mut self, lo: f32, hi: f32) -> f32 {
        let u = (self.next_u64() >> 40) as f32 / (1u64 << 24) as f32;
        lo + (hi - lo) * u
    }
}

/// The peers' parameters for an n³ grid.
pub fn peer_params(n: usize) -> Params {
    let p = PEER_SPACING;
    let ext = (n as f32 - 1.0) * p;
    let spring = |k| SpringParams {
        stiffness: k,
        damping: 2.0,
    };
    Params {
        material: Material {
            structural: spring(5000.0),
            shear: spring(2500.0),
            bend: spring(1000.0),
        },
        interior_mass: 1.0,
        world: World {
            gravity: Vec3::new(0.0, -9.81, 0.0),
            wind: Vec3::ZERO,
            drag: 0.05,
            room: Room {
                min: Vec3::new(0.2 * p, 0.0, 0.2 * p),
                max: Vec3::splat(ext - 0.2 * p),
            },
            restitution: 0.5,
            friction: 0.0,
        },
        solver: Solver {
            integrator: Integrator::SymplecticEuler,
            dt: PEER_DT,
            auto_dt: false,
            integrations: 1,
            ..Solver::default()
        },
        // The peers' model has no particle contacts.
        contacts: crate::contact::Contacts {
            enabled: false,
            ..Default::default()
        },
    }
}

/// The peers' lattice and initial state for an n³ grid.
pub fn peer_setup(n: usize, seed: u64) -> (Lattice, Params, State) {
    let lattice = Lattice::new([n, n, n], PEER_SPACING, Vec3::ZERO);
    // The peers' model: every particle 1 kg, every spring whole.
    let mut state = State::uniform(&lattice, 1.0);
    let mut rng = SplitMix64(seed);
    let jitter = 0.1 * PEER_SPACING;
    for i in 0..lattice.len() {
        let x = lattice.rest_position(i)
            + Vec3::new(
                rng.uniform(-jitter, jitter),
                rng.uniform(-jitter, jitter),
                rng.uniform(-jitter, jitter),
            );
        let v = Vec3::new(
            rng.uniform(-0.1, 0.1),
            -1.0 + rng.uniform(-0.1, 0.1),
            rng.uniform(-0.1, 0.1),
        );
        state.pos.set(i, x);
        state.vel.set(i, v);
    }
    let (cx, cy) = (n as i32 / 2, n as i32 / 2);
    for i in 0..lattice.len() {
        let [ix, iy, _] = lattice.coords(i).map(|c| c as i32);
        for (b, o) in OFFSETS.iter().enumerate() {
            let (jx, jy) = (ix + o[0], iy + o[1]);
            let crosses = ix.min(jx) < cx && ix.max(jx) >= cx;
            if crosses
                && iy < cy
                && jy < cy
                && let Some(j) = lattice.neighbour(i, b)
            {
                break_spring(&mut state.alive, i, j, b as u32);
            }
        }
    }
    state.refresh_bounds(&lattice);
    (lattice, peer_params(n), state)
}
