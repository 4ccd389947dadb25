//! The large-step solver: Vertex Block Descent (Chen, Macklin, Zhou and Kaufman, "Vertex
//! Block Descent", SIGGRAPH 2024) on the lattice, [`Integrator::Vbd`].
//!
//! # Method
//!
//! One integration of length h is a step of implicit Euler, written as the minimum of the
//! incremental potential
//!
//! ```text
//! G(x) = Σ_i m_i/(2h²)·|x_i − y_i|² + Σ_springs ½·k·(|x_j − x_i| − L₀)² − Σ_i m_i·g·x_i,
//! y_i = x_i(t) + h·v_i(t)
//! ```
//!
//! (plus the damping and pull terms below). Instead of one global Newton solve, VBD
//! descends G one particle at a time: with its neighbours held, particle i takes the
//! Newton step Δx = H_i⁻¹·f_i of its own 3×3 problem, where f_i = −∂G/∂x_i (inertia,
//! springs, gravity, drag, pulls) and H_i is the 3×3 Hessian block:
//!
//! ```text
//! H_i = m_i/h²·I + Σ_springs [ (k + c/h)·n·nᵀ + k·max(0, 1 − L₀/l)·(I − n·nᵀ) ]
//!       + (drag/h)·I + (k_pull + c_pull/h)·I
//! ```
//!
//! (a spring's transverse term is dropped when it is compressed, which keeps H_i positive
//! definite: the step always goes downhill). The damping of a spring, c·((v_j − v_i)·n)·n
//! with v = (x − x(t))/h, is the implicit form of the explicit schemes' damping, the
//! same constants. Particles are swept in Gauss-Seidel order, each seeing its
//! neighbours' newest positions, `solver.iterations` sweeps per integration; at the end
//! v = (x − x(t))/h, and the walls, contacts and blades act as they do after an explicit
//! integration.
//!
//! # Colours, parallelism and determinism
//!
//! A spring joins particles at most 2 apart on each axis, so particles whose coordinates
//! agree mod 3 on every axis never share one: the 27 colours (ix mod 3, iy mod 3, iz mod
//! 3) are updated one after another, each colour's particles all at once (on the GPU,
//! step.wgsl's `vbd_sweep`: one dispatch per colour). On the CPU the rows (ix, iy)
//! of one class (ix mod 3, iy mod 3) are independent for the same reason, so a thread
//! takes whole rows and sweeps the row's three z-colours in order: 9 parallel phases per
//! sweep instead of 27, in exactly the 27 colours' order. A particle's update depends
//! only on values fixed before its colour's turn, so the result does not depend on the
//! number of threads (bit-identical, tested), and the GPU runs the same sweeps in the
//! same order (it solves each 3×3 system in f32, scaled, where the CPU uses f64).
//!
//! # Walls, pins, pulls
//!
//! The room's walls are constraints of each particle's solve: where the free Newton
//! step would leave the room, that axis ends on the wall and the other axes solve the
//! 3×3 system with it held (`step_within_walls`; a clamp alone would let the held axis'
//! coupling push a particle on the floor sideways, so a resting body would never be
//! exactly still). The wall's reaction force from the last sweep gives the bounce
//! (restitution of the incoming speed for an impact, none for a resting contact) and the
//! Coulomb friction's impulse, as the explicit schemes' walls do with the bounce's
//! impulse (`walls`). Pinned and absent particles are skipped. A pull
//! ([`super::ExternalForce`]) is a damped spring to its target, implicit too, so a stiff
//! grab is stable at any step.
//!
//! # Decision: VBD rather than XPBD, and the default iterations
//!
//! Both are stable at large steps. VBD was chosen because it minimises the same energy
//! as the explicit schemes with the same constants (E, ν, the damping coefficients), so
//! a converged VBD step is implicit Euler of *this* model, and its static equilibria are
//! the explicit solver's; XPBD's compliance reaches that only in the limit of many
//! substeps, and its damping is a separate parameter. The lattice also suits VBD: a
//! fixed 27-colouring with no graph colouring step, one thread per particle, no
//! constraint lists. XPBD was not built, so the choice was not measured against it.
//!
//! The default of [`crate::params::DEFAULT_VBD_ITERATIONS`] = 10 sweeps, measured in
//! `tests/vbd.rs` at dt = 1/60 s: the rigid preset's cantilever (L = 0.2 m, p = 1.25 cm)
//! rests within 0.1 % of the explicit solver's tip; at 10× the rigid modulus the tip
//! is 13 % off with 10 sweeps and 0.3 % with 20 (Gauss-Seidel carries a correction
//! only a few particles per sweep, so a stiff body needs more sweeps to feel its pins).
//! With 20 the sweeps cost twice as much, so 10 is the default and a stiff scene raises
//! `iterations`.
//!
//! # What it does not do yet
//!
//! - It is not faster than the explicit step on this machine below a million particles:
//!   a sweep is scalar (24 springs from both ends and a 3×3 solve per particle) and costs
//!   about 13 explicit integrations. `sectio bench --realtime scenes/paper-soft.toml`
//!   (2 cores): at 99k particles VBD (10 sweeps, 1/60 s) runs 0.058× real time, the
//!   explicit step at its auto dt 0.141×; at 1M both about 0.005×. A colour-major layout
//!   in which each colour's particles and their neighbours are contiguous runs would let
//!   the sweep vectorise as the explicit loop does.
//! - With few sweeps, boundary forces reach the bulk late: a box pushed along the floor
//!   at 1 m/s slides 0.42 m with 10 sweeps, 0.11 m with 50, 0.088 m under the explicit
//!   step (`tests/vbd.rs`).

//! # Damping
//!
//! Implicit Euler damps: a mode of frequency ω loses a factor 1/√(1 + ω²h²) of its
//! amplitude per step besides the material's damping. Measured on the rigid cantilever
//! released straight with no air (period 0.175 s, 11 steps of 1/60 s): a period keeps
//! 0.86 of the swing under VBD, against 0.994 under the explicit step at 10⁻⁴ s.

use std::sync::atomic::AtomicU32;
use std::sync::atomic::Ordering::Relaxed;

use glam::Vec3;
use rayon::prelude::*;

use super::{Motion, RowOut, RowStats, Special, SpringExtremes, SpringTable, SpringTables};
use super::{hold, row_stats};
use crate::lattice::{BITS, Lattice};
use crate::state::{SpringShares, State, Vec3s, flags};

/// The fastest a particle may move under VBD before the step counts as a blow-up [m/s].
///
/// The explicit schemes bound a particle's travel per integration by two spacings; at
/// VBD's long steps that is a few metres per second, which a falling body passes. So VBD
/// bounds the speed itself: 100 m/s is far beyond anything in a room (a fall of 500 m),
/// and a diverging solve passes it at once.
pub const VBD_MAX_SPEED: f32 = 100.0;

/// The farthest a particle may travel in one VBD integration of length `h` on a lattice
/// of spacing `spacing` [m]: the explicit bound or [`VBD_MAX_SPEED`]·h, the larger.
pub fn vbd_travel_bound(spacing: f32, h: f32) -> f32 {
    super::travel_bound(spacing).max(VBD_MAX_SPEED * h)
}

/// The positions as the sweeps update them in place from many threads: relaxed atomic
/// words (plain loads and stores on the machines we run on), so that the colouring, not
/// `unsafe`, is what keeps threads apart. Within one colour class's phase a thread
/// writes the particles of its own rows only and reads its own rows and rows of other
/// classes, which nobody writes meanwhile (no spring joins two rows of one class), so
/// every value read is the one the Gauss-Seidel order prescribes.
#[derive(Default)]
pub(super) struct Scratch {
    x: Vec<AtomicU32>,
    y: Vec<AtomicU32>,
    z: Vec<AtomicU32>,
    /// The walls' reaction force on each particle in its last update of this integration,
    /// per axis (zero off the walls, and before the first sweep).
    reaction: [Vec<AtomicU32>; 3],
}

impl Scratch {
    fn resize(&mut self, n: usize) {
        if self.x.len() != n {
            let words = || (0..n).map(|_| AtomicU32::new(0)).collect();
            (self.x, self.y, self.z) = (words(), words(), words());
            self.reaction = [words(), words(), words()];
        }
    }

    #[inline(always)]
    fn get(&self, i: usize) -> Vec3 {
        let f = |a: &[AtomicU32]| f32::from_bits(a[i].load(Relaxed));
        Vec3::new(f(&self.x), f(&self.y), f(&self.z))
    }

    #[inline(always)]
    fn reaction(&self, i: usize) -> Vec3 {
        let f = |a: &[AtomicU32]| f32::from_bits(a[i].load(Relaxed));
        Vec3::new(
            f(&self.reaction[0]),
            f(&self.reaction[1]),
            f(&self.reaction[2]),
        )
    }

    #[inline(always)]
    fn set_reaction(&self, i: usize, r: Vec3) {
        for (a, v) in self.reaction.iter().zip(r.to_array()) {
            a[i].store(v.to_bits(), Relaxed);
        }
    }

    #[inline(always)]
    fn set(&self, i: usize, v: Vec3) {
        self.x[i].store(v.x.to_bits(), Relaxed);
        self.y[i].store(v.y.to_bits(), Relaxed);
        self.z[i].store(v.z.to_bits(), Relaxed);
    }
}

/// A symmetric 3×3 matrix: xx, yy, zz, xy, xz, yz.
#[derive(Clone, Copy)]
struct Sym3([f32; 6]);

impl Sym3 {
    fn diagonal(d: f32) -> Self {
        Sym3([d, d, d, 0.0, 0.0, 0.0])
    }

    /// self += a·n·nᵀ + t·I
    #[inline(always)]
    fn add_spring(&mut self, n: Vec3, a: f32, t: f32) {
        let m = &mut self.0;
        m[0] += a * n.x * n.x + t;
        m[1] += a * n.y * n.y + t;
        m[2] += a * n.z * n.z + t;
        m[3] += a * n.x * n.y;
        m[4] += a * n.x * n.z;
        m[5] += a * n.y * n.z;
    }

    /// H·v
    #[inline(always)]
    fn mul(&self, v: Vec3) -> Vec3 {
        let [a, d, g, b, c, e] = self.0;
        Vec3::new(
            a * v.x + b * v.y + c * v.z,
            b * v.x + d * v.y + e * v.z,
            c * v.x + e * v.y + g * v.z,
        )
    }

    /// The same matrix with axis `k`'s row and column replaced by the identity's.
    #[inline(always)]
    fn fixing(mut self, k: usize) -> Self {
        let m = &mut self.0;
        m[k] = 1.0;
        match k {
            0 => (m[3], m[4]) = (0.0, 0.0),
            1 => (m[3], m[5]) = (0.0, 0.0),
            _ => (m[4], m[5]) = (0.0, 0.0),
        }
        self
    }

    /// H⁻¹·f by the adjugate (H is positive definite: its diagonal holds m/h² > 0), in
    /// f64: the determinant is cubic in H's entries, which reach 10¹⁴ for the stiffest
    /// materials scenes allow, past f32's range.
    #[inline(always)]
    fn solve(&self, f: Vec3) -> Vec3 {
        let [a, d, g, b, c, e] = self.0.map(f64::from); // [[a b c] [b d e] [c e g]]
        let f = f.as_dvec3();
        let ca = d * g - e * e;
        let cb = c * e - b * g;
        let cc = b * e - c * d;
        let det = a * ca + b * cb + c * cc;
        let cd = a * g - c * c;
        let ce = b * c - a * e;
        let cg = a * d - b * b;
        let inv = 1.0 / det;
        (glam::DVec3::new(
            ca * f.x + cb * f.y + cc * f.z,
            cb * f.x + cd * f.y + ce * f.z,
            cc * f.x + ce * f.y + cg * f.z,
        ) * inv)
            .as_vec3()
    }
}

/// What every particle's update reads.
struct Sweep<'a> {
    motion: &'a Motion,
    state: &'a State,
    index_offset: [isize; BITS],
}

impl Sweep<'_> {
    /// The Newton step of particle `i` (not held), at its place in `x`, clamped into the
    /// room (module docs). Only inside a colour phase, on a particle of the row this
    /// thread sweeps; `table` is its slab's springs and `specials` its row's.
    #[inline]
    fn update(&self, x: &Scratch, i: usize, table: &SpringTable, specials: &[Special]) {
        let m = self.motion;
        let s = self.state;
        let (h, inv_h) = (m.h, 1.0 / m.h);
        let mass = s.mass()[i];
        let xt = s.pos.get(i);
        let di = x.get(i);
        let xi = xt + di;
        let vi = di * inv_h;
        let inertia = mass * inv_h * inv_h;
        // −∂G/∂x_i: inertia toward y = x(t) + h·v(t), gravity, drag.
        let mut f = inertia * (s.vel.get(i) * h - di) + mass * m.gravity - m.drag * (vi - m.wind);
        let mut hess = Sym3::diagonal(inertia + m.drag * inv_h);
        let mut bits = s.alive[i];
        while bits != 0 {
            let b = bits.trailing_zeros() as usize;
            bits &= bits - 1;
            let j = (i as isize + self.index_offset[b]) as usize;
            let dj = x.get(j);
            let d = (s.pos.get(j) - xt) + (dj - di);
            let len = d.length();
            if len <= 0.0 {
                continue;
            }
            let inv_len = 1.0 / len;
            let n = d * inv_len;
            let share = if b.is_multiple_of(2) {
                s.shares.of_bit(b)[i]
            } else {
                s.shares.of_bit(b ^ 1)[j]
            };
            let share = SpringShares::factor(share);
            let (k, c) = (table.stiffness[b] * share, table.damping[b] * share);
            let vj = dj * inv_h;
            let along = k * (len - table.rest[b]) + c * (vj - vi).dot(n);
            f += along * n;
            let transverse = k * (1.0 - table.rest[b] * inv_len).max(0.0);
            hess.add_spring(n, k + c * inv_h - transverse, transverse);
        }
        if !specials.is_empty() {
            let lo = specials.partition_point(|p| p.particle < i);
            for p in specials[lo..].iter().take_while(|p| p.particle == i) {
                let e = &p.force;
                f += e.at(xi, vi);
                let stiff = e.stiffness + e.damping * inv_h;
                hess.0[0] += stiff;
                hess.0[1] += stiff;
                hess.0[2] += stiff;
            }
        }
        let (d, reaction) = step_within_walls(m, xt, di, hess, f, x.reaction(i));
        x.set(i, d);
        x.set_reaction(i, reaction);
    }
}

/// The Newton step from displacement `di` with the room's walls as constraints: where
/// the free step would leave the room, that axis ends on the wall and the others solve
/// the 3×3 system with it held (so a particle on the floor is not pushed sideways by
/// its coupling to the axis the floor holds), with the wall's Coulomb friction on them:
/// a force −μ·N·u/max(|u|, ε_v·h) against the tangential displacement u, N the normal
/// force of the particle's last update (`last_reaction`: the previous sweep's; none in
/// an integration's first sweep), linearised like every other force (a lagged,
/// regularised friction as implicit solvers use: full μ·N while sliding faster than
/// [`FRICTION_STICK_SPEED`], a stiff damper holding it below). Returns the new
/// displacement and the walls' reaction force on the particle (zero on free axes).
#[inline(always)]
fn step_within_walls(
    m: &Motion,
    xt: Vec3,
    di: Vec3,
    mut hess: Sym3,
    mut f: Vec3,
    last_reaction: Vec3,
) -> (Vec3, Vec3) {
    let mut d = di + hess.solve(f);
    if !d.is_finite() {
        // A diverging solve stays non-finite, so the step reports it.
        return (d, Vec3::ZERO);
    }
    let mut held = [false; 3];
    let mut on_wall = d;
    let mut rubbed = [false; 3];
    for _ in 0..3 {
        let target = in_room(m, xt, d);
        let mut more = false;
        for k in 0..3 {
            if target[k] != d[k] && !held[k] {
                held[k] = true;
                on_wall[k] = target[k];
                more = true;
            }
        }
        if !more {
            break;
        }
        for k in 0..3 {
            if !held[k] || rubbed[k] {
                continue;
            }
            rubbed[k] = true;
            add_friction(m, k, last_reaction[k].abs(), di, &mut hess, &mut f);
        }
        // Δ with the held axes prescribed: H_ff·Δ_f = f_f − H_fc·Δ_c.
        let mut fixed = Vec3::ZERO;
        for k in (0..3).filter(|&k| held[k]) {
            fixed[k] = on_wall[k] - di[k];
        }
        let mut rest = f - hess.mul(fixed);
        let mut reduced = hess;
        for k in (0..3).filter(|&k| held[k]) {
            reduced = reduced.fixing(k);
            rest[k] = fixed[k];
        }
        d = di + reduced.solve(rest);
        for k in (0..3).filter(|&k| held[k]) {
            d[k] = on_wall[k];
        }
    }
    let d = in_room(m, xt, d);
    if !held.contains(&true) {
        return (d, Vec3::ZERO);
    }
    // The force the walls supply: H·Δ − f on the held axes.
    let reaction = hess.mul(d - di) - f;
    let mask = Vec3::new(
        f32::from(u8::from(held[0])),
        f32::from(u8::from(held[1])),
        f32::from(u8::from(held[2])),
    );
    (d, reaction * mask)
}

/// Below this tangential speed the walls' friction holds a particle as a stiff damper
/// instead of the full Coulomb force μ·N (the regularisation of [`step_within_walls`])
/// [m/s].
pub const FRICTION_STICK_SPEED: f32 = 1e-3;

/// The friction of a wall normal to axis `k` pressing with force `normal`, on the other
/// two axes, added to the particle's force and Hessian at displacement `di`.
#[inline(always)]
fn add_friction(m: &Motion, k: usize, normal: f32, di: Vec3, hess: &mut Sym3, f: &mut Vec3) {
    if m.friction <= 0.0 || normal <= 0.0 {
        return;
    }
    let (a, b) = ((k + 1) % 3, (k + 2) % 3);
    let slip = (di[a] * di[a] + di[b] * di[b]).sqrt();
    // The force per unit displacement: μ·N/|u| sliding, μ·N/(ε_v·h) sticking.
    let kappa = m.friction * normal / slip.max(FRICTION_STICK_SPEED * m.h);
    f[a] -= kappa * di[a];
    f[b] -= kappa * di[b];
    hess.0[a] += kappa;
    hess.0[b] += kappa;
}

/// The displacement `d` from `xt`, shortened on each axis where xt + d would leave the
/// room so that it ends on the wall.
#[inline(always)]
fn in_room(m: &Motion, xt: Vec3, d: Vec3) -> Vec3 {
    if !d.is_finite() {
        // A diverging solve stays non-finite, so the step reports it (a clamp would
        // put NaN on a wall).
        return d;
    }
    let x = xt + d;
    let clamped = x.clamp(m.room.min, m.room.max);
    Vec3::select(x.cmpeq(clamped), d, clamped - xt)
}

/// The rows (ix, iy) of each class (ix mod 3, iy mod 3), class 3·(ix mod 3) + iy mod 3.
fn row_classes(dims: [usize; 3]) -> [Vec<usize>; 9] {
    let [nx, ny, _] = dims;
    std::array::from_fn(|class| {
        let (ax, ay) = (class / 3, class % 3);
        (ax..nx)
            .step_by(3)
            .flat_map(|ix| (ay..ny).step_by(3).map(move |iy| ix * ny + iy))
            .collect()
    })
}

/// One VBD integration (module docs): the initial guess, `iterations` sweeps, then the
/// velocities, (`FUSED`) the walls and each row's statistics, into the back buffers.
#[allow(clippy::too_many_arguments)]
pub(super) fn integrate<const FUSED: bool>(
    lattice: &Lattice,
    tables: &SpringTables,
    motion: &Motion,
    state: &State,
    specials: &[Special],
    iterations: u32,
    x: &mut Scratch,
    next_pos: &mut Vec3s,
    next_vel: &mut Vec3s,
) -> Vec<RowStats> {
    let [_, ny, nz] = lattice.dims;
    x.resize(lattice.len());
    initial_guess(motion, state, x);
    let sweep = Sweep {
        motion,
        state,
        index_offset: std::array::from_fn(|b| lattice.index_offset(b)),
    };
    // Each row with its spring table and its specials, found once for all the sweeps.
    let classes = row_classes(lattice.dims).map(|rows| {
        rows.into_iter()
            .map(|row| {
                let base = row * nz;
                let lo = specials.partition_point(|p| p.particle < base);
                let hi = specials.partition_point(|p| p.particle < base + nz);
                (base, tables.of_slab(lattice, row / ny), &specials[lo..hi])
            })
            .collect::<Vec<_>>()
    });
    let x = &*x;
    let held = |i: usize| state.flags[i] & flags::HELD != 0;
    for _ in 0..iterations {
        for rows in &classes {
            rows.par_iter().for_each(|&(base, table, specials)| {
                for az in 0..3 {
                    for iz in (az..nz).step_by(3) {
                        let i = base + iz;
                        if !held(i) {
                            sweep.update(x, i, table, specials);
                        }
                    }
                }
            });
        }
    }
    finish::<FUSED>(lattice, motion, state, x, next_pos, next_vel)
}

/// The start of the sweeps: the inertial guess d = h·v(t) (x(t) + h·v(t), on the walls
/// where it would leave the room), none for a held particle.
///
/// Chen et al. start from the inertia plus an adaptive part of gravity (the particle's
/// last acceleration along g, clamped to [0, |g|]). Measured on a stiff cantilever at
/// 1/60 s (`tests/vbd.rs`'s history), that pumps energy into slow modes whenever the
/// sweeps have not converged: the beam flapped to the floor. A start with the whole
/// h²·g makes the resting state a fixed point only of fully converged sweeps (the
/// cantilever rested at 6× its deflection). From the inertia alone, the resting state
/// is a fixed point of any number of sweeps away from the walls, and a free particle falls exactly (its
/// Newton step is exact), so this start is kept.
fn initial_guess(m: &Motion, state: &State, x: &Scratch) {
    let h = m.h;
    let (pos, vel) = (&state.pos, &state.vel);
    (0..state.len()).into_par_iter().for_each(|i| {
        let d = if state.flags[i] & flags::HELD != 0 {
            Vec3::ZERO
        } else {
            in_room(m, pos.get(i), vel.get(i) * h)
        };
        x.set(i, d);
        x.set_reaction(i, Vec3::ZERO);
    });
}

/// The velocities (x − x(t))/h, pinned particles at rest where they were, then
/// (`FUSED`) the walls and the statistics of every row (unfused: only the springs').
fn finish<const FUSED: bool>(
    lattice: &Lattice,
    motion: &Motion,
    state: &State,
    x: &Scratch,
    next_pos: &mut Vec3s,
    next_vel: &mut Vec3s,
) -> Vec<RowStats> {
    let nz = lattice.row_len();
    let inv_h = 1.0 / motion.h;
    let longest = longest_springs(lattice, state, x);
    let pos = &state.pos;
    super::chunks_of(next_pos, next_vel, nz)
        .enumerate()
        .map(|(row, mut out)| {
            let base = row * nz;
            for t in 0..nz {
                let i = base + t;
                let d = x.get(i);
                let p = pos.get(i) + d;
                let v = d * inv_h;
                (out.x[t], out.y[t], out.z[t]) = (p.x, p.y, p.z);
                (out.vx[t], out.vy[t], out.vz[t]) = (v.x, v.y, v.z);
            }
            walls(motion, state, x, base, &mut out);
            for (t, &f) in state.flags[base..base + nz].iter().enumerate() {
                if f & flags::HELD != 0 {
                    hold(&mut out, t, pos.get(base + t));
                }
            }
            let springs = SpringExtremes {
                longest: longest[row],
                fastest: 0.0,
            };
            if !FUSED {
                return RowStats::springs_only(springs);
            }
            let r = base..base + nz;
            let old = [&pos.x[r.clone()], &pos.y[r.clone()], &pos.z[r]];
            row_stats(&out, old, springs)
        })
        .collect()
}

/// The walls on one row's new velocities, from the reactions of the particles' last
/// updates: on an axis a wall held, the normal velocity is the bounce of the incoming
/// one, −e·v(t), for an impact (the particle started off the wall, moving into it
/// faster than [`super::resting_speed`]) and 0 for a resting contact. (The friction
/// acted inside the solve: [`step_within_walls`].)
fn walls(m: &Motion, state: &State, x: &Scratch, base: usize, out: &mut RowOut<'_>) {
    let (lo, hi) = (m.room.min, m.room.max);
    for t in 0..out.x.len() {
        let i = base + t;
        let reaction = x.reaction(i);
        if reaction == Vec3::ZERO {
            continue;
        }
        let (xt, vt) = (state.pos.get(i), state.vel.get(i));
        let mut v = Vec3::new(out.vx[t], out.vy[t], out.vz[t]);
        for k in (0..3).filter(|&k| reaction[k] != 0.0) {
            let r = reaction[k];
            let into = (r > 0.0 && vt[k] < 0.0) || (r < 0.0 && vt[k] > 0.0);
            v[k] = if into && m.is_impact(vt[k], xt[k], lo[k], hi[k]) {
                -m.restitution * vt[k]
            } else {
                0.0
            };
        }
        (out.vx[t], out.vy[t], out.vz[t]) = (v.x, v.y, v.z);
    }
}

/// The longest alive spring of each row at the new positions (the cut's reach and the
/// overstretch check; the springs of a row's even bits, each spring once).
fn longest_springs(lattice: &Lattice, state: &State, x: &Scratch) -> Vec<f32> {
    let nz = lattice.row_len();
    let offset: [isize; BITS] = std::array::from_fn(|b| lattice.index_offset(b));
    (0..lattice.rows())
        .into_par_iter()
        .map(|row| {
            let mut longest = 0.0f32;
            for i in row * nz..(row + 1) * nz {
                let mut bits = state.alive[i] & EVEN;
                while bits != 0 {
                    let b = bits.trailing_zeros() as usize;
                    bits &= bits - 1;
                    let j = (i as isize + offset[b]) as usize;
                    let d = (state.pos.get(j) - state.pos.get(i)) + (x.get(j) - x.get(i));
                    longest = longest.max(d.length());
                }
            }
            longest
        })
        .collect()
}

/// The even bits: each spring once.
const EVEN: u32 = 0x0055_5555;

#[cfg(test)]
mod tests {
    use super::*;

    use crate::lattice::OFFSETS;

    #[test]
    fn same_class_rows_share_no_spring() {
        let classes = row_classes([7, 8, 5]);
        let ny = 8;
        for rows in &classes {
            for &a in rows {
                for &b in rows {
                    let (ax, ay) = ((a / ny) as i32, (a % ny) as i32);
                    let (bx, by) = ((b / ny) as i32, (b % ny) as i32);
                    let touch = OFFSETS.iter().any(|o| o[0] == bx - ax && o[1] == by - ay);
                    assert!(a == b || !touch, "rows {a} and {b} of one class touch");
                }
            }
        }
        let all: usize = classes.iter().map(Vec::len).sum();
        assert_eq!(all, 7 * 8);
    }

    #[test]
    fn the_symmetric_solve_inverts() {
        let mut h = Sym3::diagonal(2.0);
        h.add_spring(Vec3::new(0.6, 0.8, 0.0), 3.0, 0.5);
        let f = Vec3::new(1.0, -2.0, 0.5);
        let x = h.solve(f);
        let [a, d, g, b, c, e] = h.0;
        let back = Vec3::new(
            a * x.x + b * x.y + c * x.z,
            b * x.x + d * x.y + e * x.z,
            c * x.x + e * x.y + g * x.z,
        );
        assert!((back - f).length() < 1e-5, "{back} != {f}");
    }
}
