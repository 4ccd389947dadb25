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
//! takes whole slabs of a class's rows and sweeps their three z-colours in order: 9
//! parallel phases per sweep instead of 27, in exactly the 27 colours' order. A
//! particle's update depends only on values fixed before its colour's turn, so the
//! result does not depend on the number of threads (bit-identical, tested), and the GPU
//! runs the same sweeps in the same order (it solves each 3×3 system in f32, scaled,
//! where the CPU uses f64).
//!
//! # Decision: the sweeps on a layout by colour (`vbd/classes.rs`)
//!
//! In the lattice's order one colour's particles lie three places apart, so the first
//! version of the sweep updated one particle at a time, each spring a scalar sum: about
//! 660 ns per particle update on one core, everything else in the loop included
//! (0.025× real time at 99k particles, 10 sweeps). The sweeps now copy the particles,
//! once per integration, into one set of arrays per class, each z-colour's particles
//! contiguous and each spring direction's other ends at one fixed offset, and update
//! runs of up to 256 slots with straight loops that LLVM vectorizes (8 lanes with
//! AVX2); the expressions and their order are the scalar update's, so the results are
//! bit-identical to it (compared on dropped, cut, pulled and voxelised scenes when the
//! layout replaced it; `tests/golden_hash.rs` pins one). Measured with `sectio bench
//! --realtime scenes/paper-soft.toml --particles 10000,100000 --seconds 0.5` on the
//! project's 2-core AMD EPYC (Zen 2), the binaries before and after taking turns, three
//! rounds (README, "The large-step solver"): at 99k particles 5.2× the real-time factor
//! on one thread, 4.3× on two. Tried and dropped, same bench at 100k on one thread, the
//! binaries taking turns: four spring directions summed in one pass (each lane's force
//! and Hessian loaded and stored once per four springs): 0.161 and 0.146× real time
//! against 0.166 and 0.151× without (two rounds), no gain; the velocities d/h computed
//! in the spring loop instead of loaded: 0.162 / 0.157 / 0.152× against 0.169 / 0.164 /
//! 0.157×, 4 % slower.
//!
//! A spring's damping is taken from its ends' relative displacement, (c/h)·((d_j −
//! d_i)·n) with c/h per unit of share computed once per direction ([`per_unit`]):
//! d_j − d_i is already part of the spring's vector, so the loop loads no velocities
//! and does 6 fewer multiplies and subtractions per spring (the same force, rounded
//! otherwise). One thread, 100k particles, five rounds taking turns: 0.160 / 0.153 /
//! 0.145 / 0.154 / 0.178× real time against 0.127 / 0.137 / 0.154 / 0.148 / 0.161×
//! before (the machine was loaded that hour), about 10 %.
//!
//! Tried on 22 December 2026 and dropped, `sectio bench --realtime scenes/paper-soft.toml
//! --particles 100000 --integrators vbd`, the binaries taking turns:
//! - all 24 directions summed per chunk of 8 lanes with the force and Hessian in
//!   registers (explicit SIMD, the `wide` crate's `f32x8`): 0.24-0.27× against
//!   0.31-0.34× on two threads. Written as plain loops over 8 lanes, LLVM kept some of
//!   the sums in memory and turned their selects into masked stores (microcoded on Zen
//!   2, never forwarded to the next load): 0.12-0.22×;
//! - 1/√x by the bit trick and two Newton steps instead of the square root and the
//!   division (no divider at all): 0.28-0.29× against 0.31-0.33×: the divider works
//!   beside the multiply pipes, which the Newton steps load, and its chain is no
//!   shorter;
//! - the runs padded to whole SIMD widths (no scalar remainder): no change;
//! - the loop split in two, each spring's geometry (n, l, 1/l, the closing) into a
//!   scratch first and the sums after it, to shorten each lane's chain: one thread,
//!   0.155 / 0.136 / 0.132 / 0.184× against 0.176 / 0.168 / 0.170 / 0.161×, slower;
//! - fused multiply-adds (`f32::mul_add`, vfmadd with FMA) for the length, the closing,
//!   the force sums and the Hessian's diagonal, the scalar reference sweeps alike (23
//!   December 2026): one thread, 0.192 / 0.202 / 0.199× against 0.190 / 0.187 /
//!   0.197×, about 3 %, not worth results that differ between builds with and without
//!   FMA.
//!
//! So the loop is bound by each lane's chain of dependent operations (the square root
//! and the division in the middle of it: about 55 cycles per 8 lanes and direction on
//! this machine) and by the multiply pipes, not by its loads and stores.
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
//! is 1.1 % short with 10 sweeps and 0.3 % long with 20 (measured 22 December 2026;
//! an earlier note said 13 % with 10, which the current sweeps no longer give).
//! Gauss-Seidel carries a correction only a few particles per sweep, so a stiff body
//! needs more sweeps to feel its pins. With 20 the sweeps cost twice as much, so 10 is
//! the default and a stiff scene raises `iterations`.
//!
//! Tried and dropped (22 December 2026): Chebyshev acceleration of the sweeps (Wang
//! 2015, as Chen et al. use it: after sweep k ≥ 2, d ← ω_k·(d − d_{k−2}) + d_{k−2},
//! particles on a wall left out), prototyped on the CPU and measured with the tests of
//! `tests/vbd.rs` at 10 sweeps. With ρ = 0.8 / 0.9 / 0.95 it brings the stiff
//! cantilever from −1.06 % to +0.26 / +0.28 % / (the rigid one +5.3 % at 0.95: too
//! much), and the box pushed along the floor from 0.42 m to 0.28 / 0.23 / 0.18 m
//! (explicit 0.088 m); but a free vibration then keeps 0.75 / 0.64 / 0.51 of its swing
//! per period instead of 0.86 (explicit 0.994). Nearer convergence is nearer implicit
//! Euler, which damps a mode of ωh = 0.6 more than the unconverged sweeps do, so it
//! trades one visible difference from the explicit step for another.
//!
//! # What it does not do yet
//!
//! - It does not reach real time at 100k particles on two cores: see the README's
//!   figures. The 10 sweeps cost 24 springs from both ends per particle,
//!   each with a square root and a division, ten times per 1/60 s.
//! - With few sweeps, boundary forces reach the bulk late: a box pushed along the floor
//!   at 1 m/s slides 0.42 m with 10 sweeps, 0.11 m with 50, 0.088 m under the explicit
//!   step (`tests/vbd.rs`).

//! # Damping
//!
//! Implicit Euler damps: a mode of frequency ω loses a factor 1/√(1 + ω²h²) of its
//! amplitude per step besides the material's damping. Measured on the rigid cantilever
//! released straight with no air (period 0.175 s, 11 steps of 1/60 s): a period keeps
//! 0.86 of the swing under VBD, against 0.994 under the explicit step at 10⁻⁴ s.

mod classes;

use glam::Vec3;
use rayon::prelude::*;

use super::{Motion, RowOut, RowStats, Special, SpringExtremes, SpringTable, SpringTables};
use super::{hold, row_stats};
use crate::lattice::{BITS, Lattice};
use crate::state::{SpringShares, State, Vec3s, flags};

/// Bytes the VBD sweeps need beyond the state for a lattice of `dims`: the layout by
/// colour (`vbd/classes.rs`: a slot per particle plus the halos and margins) and the
/// result's two arrays of 12 bytes per particle.
pub fn vbd_scratch_bytes(dims: [usize; 3]) -> u64 {
    classes::layout_bytes(dims) + 24 * dims.iter().product::<usize>() as u64
}

/// The fastest a particle may move under VBD before the step counts as a blow-up [m/s].
///
/// The explicit schemes bound a particle's travel per integration by two spacings; at
/// VBD's long steps that is a few metres per second, which a falling body passes. So VBD
/// bounds the speed itself: 100 m/s is far beyond anything in a room (a fall of 500 m),
/// and a diverging solve passes it at once.
pub const VBD_MAX_SPEED: f32 = 100.0;

/// The farthest a particle may travel in one VBD integration of length `h` on a lattice
/// of spacing `spacing` \[m\]: the explicit bound or [`VBD_MAX_SPEED`]·h, the larger.
pub fn vbd_travel_bound(spacing: f32, h: f32) -> f32 {
    super::travel_bound(spacing).max(VBD_MAX_SPEED * h)
}

/// The sweeps' scratch: the particles laid out by colour class, where the sweeps work
/// ([`classes::Classes`]), and their result in the lattice's order for the velocities
/// and the walls after them.
#[derive(Default)]
pub(super) struct Scratch {
    classes: classes::Classes,
    /// Each particle's displacement over the integration.
    d: Vec3s,
    /// The walls' reaction force on each particle in its last update of this integration
    /// (zero off the walls).
    reaction: Vec3s,
}

impl Scratch {
    fn resize(&mut self, n: usize) {
        if self.d.len() != n {
            (self.d, self.reaction) = (Vec3s::zeros(n), Vec3s::zeros(n));
        }
    }
}

/// A symmetric 3×3 matrix: xx, yy, zz, xy, xz, yz.
#[derive(Clone, Copy)]
struct Sym3([f32; 6]);

impl Sym3 {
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
        Vec3::from(solve(self.0, f.to_array()))
    }
}

/// A spring direction's stiffness k and damping over the step c/h per unit of share
/// (1/[`SpringShares::ONE`] of a whole spring): a spring of `units` has k·units and
/// (c/h)·units. Its damping force is then (c/h)·((d_j − d_i)·n), the ends' relative
/// velocity (d_j − d_i)/h along the spring, and c/h is also its part of the Hessian,
/// so the sweeps' spring loop neither divides by h nor loads the velocities.
#[inline(always)]
fn per_unit(stiffness: f32, damping: f32, inv_h: f32) -> [f32; 2] {
    let unit = 1.0 / SpringShares::ONE as f32;
    [stiffness * unit, damping * inv_h * unit]
}

/// [`Sym3::solve`] on plain arrays: H (xx, yy, zz, xy, xz, yz) and f.
#[inline(always)]
fn solve(h: [f32; 6], f: [f32; 3]) -> [f32; 3] {
    let [a, d, g, b, c, e] = h.map(f64::from); // [[a b c] [b d e] [c e g]]
    let f = f.map(f64::from);
    let ca = d * g - e * e;
    let cb = c * e - b * g;
    let cc = b * e - c * d;
    let det = a * ca + b * cb + c * cc;
    let cd = a * g - c * c;
    let ce = b * c - a * e;
    let cg = a * d - b * b;
    let inv = 1.0 / det;
    [
        ((ca * f[0] + cb * f[1] + cc * f[2]) * inv) as f32,
        ((cb * f[0] + cd * f[1] + ce * f[2]) * inv) as f32,
        ((cc * f[0] + ce * f[1] + cg * f[2]) * inv) as f32,
    ]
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
    x.resize(lattice.len());
    x.classes.load(lattice, motion, state, specials);
    for _ in 0..iterations {
        x.classes.sweep(lattice, tables, motion);
    }
    x.classes.store(lattice, &mut x.d, &mut x.reaction);
    finish::<FUSED>(lattice, motion, state, x, next_pos, next_vel)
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
    let longest = longest_springs(lattice, state, &x.d);
    let pos = &state.pos;
    super::chunks_of(next_pos, next_vel, nz)
        .enumerate()
        .map(|(row, mut out)| {
            let base = row * nz;
            for t in 0..nz {
                let i = base + t;
                let d = x.d.get(i);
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
        let reaction = x.reaction.get(i);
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
/// overstretch check; the springs of a row's even bits, each spring once). Per bit, one
/// straight loop over the row takes the largest squared length (as an integer: the bits
/// of non-negative floats order as the floats do; a NaN length counts as none, as
/// `f32::max` ignores it), and one square root per row ends it: the square root is
/// monotonic and correctly rounded, so this is the largest of the springs' lengths.
fn longest_springs(lattice: &Lattice, state: &State, d: &Vec3s) -> Vec<f32> {
    let (n, nz) = (lattice.len() as isize, lattice.row_len());
    let (pos, alive) = (&state.pos, &state.alive[..]);
    (0..lattice.rows())
        .into_par_iter()
        .map(|row| {
            let mut longest = 0u32;
            let start = (row * nz) as isize;
            for b in (0..BITS).step_by(2) {
                let off = lattice.index_offset(b);
                // The row's particles whose neighbour through b lies in the lattice.
                let lo = start.max(-off) as usize;
                let hi = (start + nz as isize).min(n - off);
                if hi <= lo as isize {
                    continue;
                }
                let len = hi as usize - lo;
                let (jlo, bit) = ((lo as isize + off) as usize, 1u32 << b);
                let [pix, piy, piz] = [&pos.x, &pos.y, &pos.z].map(|a| &a[lo..lo + len]);
                let [pjx, pjy, pjz] = [&pos.x, &pos.y, &pos.z].map(|a| &a[jlo..jlo + len]);
                let [dix, diy, diz] = [&d.x, &d.y, &d.z].map(|a| &a[lo..lo + len]);
                let [djx, djy, djz] = [&d.x, &d.y, &d.z].map(|a| &a[jlo..jlo + len]);
                let alive = &alive[lo..lo + len];
                for t in 0..len {
                    let dx = (pjx[t] - pix[t]) + (djx[t] - dix[t]);
                    let dy = (pjy[t] - piy[t]) + (djy[t] - diy[t]);
                    let dz = (pjz[t] - piz[t]) + (djz[t] - diz[t]);
                    let len2 = dx * dx + dy * dy + dz * dz;
                    let on = (alive[t] & bit != 0) & !len2.is_nan();
                    longest = longest.max(if on { len2.to_bits() } else { 0 });
                }
            }
            f32::from_bits(longest).sqrt()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::params::{Integrator, Params};
    use crate::step::ExternalForce;

    /// The scalar sweep the class layout replaced (the code before 22 December 2026),
    /// kept as the reference: every particle of each of the 27 colours in turn, one at a
    /// time, in the lattice's order, its springs as a scalar sum.
    fn reference_sweeps(
        lattice: &Lattice,
        tables: &SpringTables,
        m: &Motion,
        s: &State,
        specials: &[Special],
        iterations: u32,
    ) -> (Vec3s, Vec3s) {
        let n = lattice.len();
        let (mut x, mut reactions) = (Vec3s::zeros(n), Vec3s::zeros(n));
        for i in 0..n {
            if s.flags[i] & flags::HELD == 0 {
                x.set(i, in_room(m, s.pos.get(i), s.vel.get(i) * m.h));
            }
        }
        let (h, inv_h) = (m.h, 1.0 / m.h);
        for _ in 0..iterations {
            for colour in 0..27 {
                let (ax, ay, az) = (colour / 9, colour / 3 % 3, colour % 3);
                for i in 0..n {
                    let [ix, iy, iz] = lattice.coords(i);
                    if [ix % 3, iy % 3, iz % 3] != [ax, ay, az] || s.flags[i] & flags::HELD != 0 {
                        continue;
                    }
                    let table = tables.of_slab(lattice, ix);
                    let mass = s.mass()[i];
                    let (xt, di) = (s.pos.get(i), x.get(i));
                    let (xi, vi) = (xt + di, di * inv_h);
                    let inertia = mass * inv_h * inv_h;
                    let mut f = inertia * (s.vel.get(i) * h - di) + mass * m.gravity
                        - m.drag * (vi - m.wind);
                    let diagonal = inertia + m.drag * inv_h;
                    let mut hess = Sym3([diagonal, diagonal, diagonal, 0.0, 0.0, 0.0]);
                    for b in (0..BITS).filter(|&b| s.alive[i] & (1 << b) != 0) {
                        let j = (i as isize + lattice.index_offset(b)) as usize;
                        let dj = x.get(j);
                        let rel = dj - di;
                        let d = (s.pos.get(j) - xt) + rel;
                        let len = d.length();
                        if len <= 0.0 {
                            continue;
                        }
                        let inv_len = 1.0 / len;
                        let nrm = d * inv_len;
                        let share = if b.is_multiple_of(2) {
                            s.shares.of_bit(b)[i]
                        } else {
                            s.shares.of_bit(b ^ 1)[j]
                        };
                        let [k0, ch0] = per_unit(table.stiffness[b], table.damping[b], inv_h);
                        let (k, ch) = (k0 * f32::from(share), ch0 * f32::from(share));
                        let along = k * (len - table.rest[b]) + ch * rel.dot(nrm);
                        f += along * nrm;
                        let t = k * (1.0 - table.rest[b] * inv_len).max(0.0);
                        let a = k + ch - t;
                        let e = &mut hess.0;
                        e[0] += a * nrm.x * nrm.x + t;
                        e[1] += a * nrm.y * nrm.y + t;
                        e[2] += a * nrm.z * nrm.z + t;
                        e[3] += a * nrm.x * nrm.y;
                        e[4] += a * nrm.x * nrm.z;
                        e[5] += a * nrm.y * nrm.z;
                    }
                    for p in specials.iter().filter(|p| p.particle == i) {
                        f += p.force.at(xi, vi);
                        let stiff = p.force.stiffness + p.force.damping * inv_h;
                        (0..3).for_each(|k| hess.0[k] += stiff);
                    }
                    let (d, r) = step_within_walls(m, xt, di, hess, f, reactions.get(i));
                    x.set(i, d);
                    reactions.set(i, r);
                }
            }
        }
        (x, reactions)
    }

    /// The class layout's sweeps give the scalar sweeps' displacements and reactions bit
    /// for bit: several bodies of other sizes (their own spring tables), pins, a body on
    /// the floor with friction, moving particles, cut springs, several pulls on one
    /// particle and a pull on a pinned one, and a second integration on the same layout.
    #[test]
    fn the_class_sweeps_are_the_scalar_sweeps() {
        let text = "[[objects]]\nsize = [0.1, 0.05, 0.075]\nstep = 0.025\norigin = [-0.3, 0.0, 0.0]\npin = [{ face = \"left\" }]\nmaterial = { preset = \"soft\" }\n[[objects]]\nsize = [0.125, 0.1, 0.025]\nstep = 0.025\norigin = [0.0, 0.2, 0.0]\nmaterial = { preset = \"rigid\" }\n[world]\nfriction = 0.5\nroom = { min = [-1.0, 0.0, -1.0], max = [1.0, 1.0, 1.0] }\n[solver]\nintegrator = \"vbd\"\ndt = 0.016666667\niterations = 3\n";
        let scene = crate::scene::Scene::parse(text, std::path::Path::new("t.toml"), "t")
            .unwrap_or_else(|e| panic!("{e}"));
        let lattice = &scene.lattice;
        let mut state = scene.simulation(Some(1)).expect("pool").state;
        let n = lattice.len();
        stir(&mut state);
        let params = &scene.params;
        let pinned = (0..n)
            .find(|&i| state.flags[i] & flags::PINNED != 0)
            .expect("a pin");
        let free = (0..n)
            .rev()
            .find(|&i| state.flags[i] & flags::HELD == 0)
            .expect("free");
        let pull = |i: usize, k: f32| Special {
            particle: i,
            force: ExternalForce::pull(i as u32, state.pos.get(i) + Vec3::Y * 0.05, k, 0.5),
        };
        let specials = vec![pull(pinned, 40.0), pull(free, 30.0), pull(free, 70.0)];
        class_sweeps_match(lattice, params, state, &specials, true);
    }

    /// Motion everywhere (some of it into the floor) and a few springs cut.
    fn stir(state: &mut State) {
        for i in 0..state.len() {
            let w = i as f32 * 0.37;
            state
                .vel
                .set(i, Vec3::new(w.sin(), w.cos() - 0.5, (2.0 * w).sin()) * 0.3);
            if i % 7 == 3 {
                state.alive[i] &= !(1 << (i % BITS));
            }
        }
    }

    /// [`Classes::sweep`] against [`reference_sweeps`], bit for bit, twice (the second
    /// from where the first ended); `floor`: something must touch the floor.
    fn class_sweeps_match(
        lattice: &Lattice,
        params: &Params,
        mut state: State,
        specials: &[Special],
        floor: bool,
    ) {
        let n = lattice.len();
        let (tables, motion) = (
            SpringTables::new(lattice, params),
            Motion::new(params, lattice),
        );
        let mut scratch = Scratch::default();
        for round in 0..2 {
            let (want_d, want_r) = reference_sweeps(lattice, &tables, &motion, &state, specials, 3);
            scratch.resize(n);
            scratch.classes.load(lattice, &motion, &state, specials);
            for _ in 0..3 {
                scratch.classes.sweep(lattice, &tables, &motion);
            }
            scratch
                .classes
                .store(lattice, &mut scratch.d, &mut scratch.reaction);
            let walls = (0..n).filter(|&i| want_r.get(i) != Vec3::ZERO).count();
            assert!(
                !floor || walls > 0,
                "round {round}: nothing touched the floor"
            );
            for i in 0..n {
                for (got, want) in [
                    (scratch.d.get(i), want_d.get(i)),
                    (scratch.reaction.get(i), want_r.get(i)),
                ] {
                    assert_eq!(
                        got.to_array().map(f32::to_bits),
                        want.to_array().map(f32::to_bits),
                        "round {round}, particle {i} {:?}: {got} != {want}",
                        lattice.coords(i)
                    );
                }
            }
            // The second round starts where the first ended, on the same layout.
            for i in 0..n {
                state.pos.set(i, state.pos.get(i) + want_d.get(i));
            }
        }
    }

    /// The same on a voxelised sphere, most of whose planes begin and end with absent
    /// places (the sweep runs from a plane's first particle to its last).
    #[test]
    fn the_class_sweeps_are_the_scalar_sweeps_on_a_shape() {
        use crate::shape::{Shape, mesh::TriMesh};
        let p = 0.01;
        let mesh = TriMesh::uv_sphere(glam::DVec3::splat(0.1), 7.3 * p, 30, 30);
        let shape = std::sync::Arc::new(Shape::of_mesh(&mesh, p));
        let mut lattice = Lattice::new(shape.dims, p as f32, shape.origin);
        let mut params = crate::bench::peer_params(shape.dims[0]);
        lattice.set_shape(0, shape);
        params.solver.integrator = Integrator::Vbd;
        params.solver.dt = 1.0 / 60.0;
        params.solver.iterations = 3;
        params.world.room = crate::params::Room {
            min: Vec3::splat(-1.0),
            max: Vec3::splat(1.0),
        };
        let mut state = State::at_rest(&lattice, params.interior_mass);
        stir(&mut state);
        let absent = (0..lattice.len()).filter(|&i| state.is_absent(i)).count();
        assert!(absent > lattice.len() / 4, "{absent} absent places");
        class_sweeps_match(&lattice, &params, state, &[], false);
    }

    #[test]
    fn the_symmetric_solve_inverts() {
        // 2·I + 3·n·nᵀ + 0.5·I with n = (0.6, 0.8, 0).
        let h = Sym3([3.58, 4.42, 2.5, 1.44, 0.0, 0.0]);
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
