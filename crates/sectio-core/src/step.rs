//! The physics step on the CPU, parallel over rows of particles with rayon.
//!
//! # Stages, in order (one *integration*; a step is `substeps` of them)
//!
//! 1. `accumulate_springs`: Hooke force k·(L − L₀) plus damping c·((v_j − v_i)·dir) along
//!    each alive spring, evaluated once per spring and added to both ends (Newton's third
//!    law).
//! 2. `integrate`: gravity, air drag −drag·(v − wind), external forces; then the paper's
//!    scheme or symplectic Euler ([`Integrator`]); pinned particles keep their place.
//! 3. `collide_walls`: a particle past a wall is put back on it; its normal velocity is
//!    reflected with the restitution and its tangential velocity reduced by Coulomb
//!    friction μ·(1 + e)·|v_n| (the impulse of the bounce), never reversed. No particle ever
//!    ends a step outside the room.
//!
//! # Method and decisions
//!
//! The state is struct-of-arrays and an x-slab (all iy, iz) is contiguous, so for one
//! spring direction b the neighbours of a slab's particles form another contiguous run
//! shifted by a constant: stage 1 is, per bit, one straight loop over two runs as long as
//! the slab, which LLVM turns into SIMD with no scalar tails worth counting. Pairs that
//! wrap across a row's end are not neighbours; their alive bit is never set, so they add
//! exactly zero.
//!
//! Each spring is evaluated once, from the end with the even bit, whose offset always
//! points to a later row ((+1, ·, ·), (0, +1, ·), (0, 0, +1), +2 on one axis). The square
//! root and the division are most of the cost, so this halves it (measured with `sectio
//! bench --threads 1` at 100³: 25 M particle-steps/s gathering all 24 springs per
//! particle, 34 M evaluating each once, 43 M with slab-long runs and the own end added
//! inside the spring loop).
//! Work is split into chunks of whole x-slabs. A chunk walks its slabs in order with the
//! forces of three slabs in a ring: the springs of slab s finish slab s's forces and
//! start those of s + 1 and s + 2, so slab s is integrated and written out (to the back
//! buffer: Jacobi style) as soon as its springs are done, while it is still in cache. A
//! chunk first evaluates the springs of the two slabs before it, keeping only what they
//! push into its own slabs. Every particle thus receives its terms in the same order
//! (slabs, rows, bits ascending) whatever the chunking, so the result is bit-identical
//! for any number of threads.
//!
//! The same pass records, per row, the bounds of the new positions, the longest alive
//! spring and the largest displacement; from these the cut finds the rows near the blade
//! and a bound of every spring's length without another pass over the lattice.

use glam::Vec3;
use rayon::prelude::*;

use crate::lattice::{Lattice, OFFSETS, kind_of_bit};
use crate::params::{Integrator, Params, Room};
use crate::state::{RowBounds, State, Vec3s, flags};

/// A force on one particle during the next step: a constant part plus, for the grab tool,
/// a damped spring to a target, evaluated at every integration from the particle's own
/// position and velocity (so a stiff pull stays stable however seldom the target moves):
/// `force + stiffness·(target − x) − damping·v` [N].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExternalForce {
    pub particle: u32,
    pub force: Vec3,
    /// [N/m]; 0 for a plain force.
    pub stiffness: f32,
    /// [N·s/m].
    pub damping: f32,
    pub target: Vec3,
}

impl ExternalForce {
    /// A constant force.
    pub fn constant(particle: u32, force: Vec3) -> Self {
        ExternalForce {
            particle,
            force,
            stiffness: 0.0,
            damping: 0.0,
            target: Vec3::ZERO,
        }
    }

    /// The force on the particle at position `x` with velocity `v`.
    #[inline]
    pub fn at(&self, x: Vec3, v: Vec3) -> Vec3 {
        self.force + self.stiffness * (self.target - x) - self.damping * v
    }

    /// A damped spring pulling the particle toward `target`.
    pub fn pull(particle: u32, target: Vec3, stiffness: f32, damping: f32) -> Self {
        ExternalForce {
            particle,
            force: Vec3::ZERO,
            stiffness,
            damping,
            target,
        }
    }
}

/// Scratch memory of the CPU stepper: the back buffer. Holds no simulation data between
/// steps.
#[derive(Debug, Default)]
pub struct Stepper {
    next_pos: Vec3s,
    next_vel: Vec3s,
    stats: Vec<RowStats>,
}

/// What one row reports after an integration.
#[derive(Clone, Copy, Debug)]
struct RowStats {
    bounds: RowBounds,
    longest_spring: f32,
    largest_move: f32,
    finite: bool,
}

/// The step produced a non-finite position or velocity; the state is left as it was
/// before the failing integration.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[error(
    "the simulation blew up at t = {time:.6} s (step {step}): a position or velocity became non-finite; lower dt, raise substeps or soften the material"
)]
pub struct BlowUp {
    pub time: f64,
    pub step: u64,
}

/// Per-bit constants of the spring model for one parameter set.
struct SpringTable {
    stiffness: [f32; 24],
    damping: [f32; 24],
    rest: [f32; 24],
    index_offset: [isize; 24],
}

impl SpringTable {
    fn new(lattice: &Lattice, params: &Params) -> Self {
        let mut t = SpringTable {
            stiffness: [0.0; 24],
            damping: [0.0; 24],
            rest: [0.0; 24],
            index_offset: [0; 24],
        };
        for b in 0..24 {
            let sp = params.material.of_kind(kind_of_bit(b));
            t.stiffness[b] = sp.stiffness;
            t.damping[b] = sp.damping;
            t.rest[b] = lattice.rest_length(b);
            t.index_offset[b] = lattice.index_offset(b);
        }
        t
    }
}

/// Constants of the integration stage.
#[derive(Clone, Copy)]
struct Motion {
    integrator: Integrator,
    h: f32,
    inv_mass: f32,
    gravity: Vec3,
    wind: Vec3,
    drag_over_mass: f32,
    room: Room,
    restitution: f32,
    friction: f32,
}

impl Motion {
    fn new(params: &Params) -> Self {
        let inv_mass = 1.0 / params.particle_mass;
        Motion {
            integrator: params.solver.integrator,
            h: params.solver.h(),
            inv_mass,
            gravity: params.world.gravity,
            wind: params.world.wind,
            drag_over_mass: params.world.drag * inv_mass,
            room: params.world.room,
            restitution: params.world.restitution,
            friction: params.world.friction,
        }
    }
}

/// A particle that needs more than the plain update: pinned, or pushed by a force.
#[derive(Clone, Copy, Debug)]
struct Special {
    particle: usize,
    force: ExternalForce,
    pinned: bool,
}

impl Stepper {
    pub fn new() -> Self {
        Stepper::default()
    }

    /// Advance `state` by one step of `params.solver.dt` (its substeps included).
    ///
    /// On a blow-up the state is left as it was before the failing integration and the
    /// error says when it happened.
    pub fn step(
        &mut self,
        lattice: &Lattice,
        params: &Params,
        state: &mut State,
        external: &[ExternalForce],
    ) -> Result<(), BlowUp> {
        let n = lattice.len();
        if self.next_pos.len() != n {
            self.next_pos = Vec3s::zeros(n);
            self.next_vel = Vec3s::zeros(n);
        }
        let table = SpringTable::new(lattice, params);
        let motion = Motion::new(params);
        let specials = specials(state, external);
        for _ in 0..params.solver.substeps {
            self.integrate_once(lattice, &table, &motion, state, &specials);
            if self.stats.iter().any(|s| !s.finite) {
                return Err(BlowUp {
                    time: state.time,
                    step: state.steps,
                });
            }
            std::mem::swap(&mut state.pos, &mut self.next_pos);
            std::mem::swap(&mut state.vel, &mut self.next_vel);
            state.time += f64::from(motion.h);
        }
        state.steps += 1;
        state.row_bounds.clear();
        state.row_bounds.extend(self.stats.iter().map(|s| s.bounds));
        let longest = self
            .stats
            .iter()
            .map(|s| s.longest_spring)
            .fold(0.0, f32::max);
        let largest_move = self
            .stats
            .iter()
            .map(|s| s.largest_move)
            .fold(0.0, f32::max);
        // Springs were measured before the last move; each end moved at most `largest_move`.
        state.reach = longest + 2.0 * largest_move;
        Ok(())
    }

    fn integrate_once(
        &mut self,
        lattice: &Lattice,
        table: &SpringTable,
        motion: &Motion,
        state: &State,
        specials: &[Special],
    ) {
        let [nx, ny, nz] = lattice.dims;
        let slab = ny * nz;
        // Chunks of whole slabs; each recomputes the springs of the two slabs before it.
        // Two chunks per thread balance the load while keeping that overhead small. The
        // chunking does not change the result (see the module docs).
        let chunks = (2 * rayon::current_num_threads()).clamp(1, nx);
        let chunk_slabs = nx.div_ceil(chunks);
        let len = chunk_slabs * slab;
        let np = &mut self.next_pos;
        let nv = &mut self.next_vel;
        let parts = (
            np.x.par_chunks_mut(len),
            np.y.par_chunks_mut(len),
            np.z.par_chunks_mut(len),
            nv.x.par_chunks_mut(len),
            nv.y.par_chunks_mut(len),
            nv.z.par_chunks_mut(len),
        );
        let stats: Vec<Vec<RowStats>> = parts
            .into_par_iter()
            .enumerate()
            .map(|(c, (x, y, z, vx, vy, vz))| {
                let out = RowOut {
                    x,
                    y,
                    z,
                    vx,
                    vy,
                    vz,
                };
                let first = c * chunk_slabs;
                let last = (first + chunk_slabs).min(nx);
                integrate_slabs(
                    lattice.dims,
                    first..last,
                    table,
                    motion,
                    state,
                    out,
                    specials,
                )
            })
            .collect();
        self.stats.clear();
        self.stats.extend(stats.into_iter().flatten());
    }
}

/// Pinned particles and external forces, sorted by particle.
fn specials(state: &State, external: &[ExternalForce]) -> Vec<Special> {
    let mut list: Vec<Special> = state
        .flags
        .iter()
        .enumerate()
        .filter(|(_, f)| **f & flags::PINNED != 0)
        .map(|(i, _)| Special {
            particle: i,
            force: ExternalForce::constant(i as u32, Vec3::ZERO),
            pinned: true,
        })
        .collect();
    for e in external {
        let i = e.particle as usize;
        if i < state.len() {
            list.push(Special {
                particle: i,
                force: *e,
                pinned: state.is_pinned(i),
            });
        }
    }
    list.sort_by_key(|s| s.particle);
    list
}

/// The back-buffer slices of one row.
struct RowOut<'a> {
    x: &'a mut [f32],
    y: &'a mut [f32],
    z: &'a mut [f32],
    vx: &'a mut [f32],
    vy: &'a mut [f32],
    vz: &'a mut [f32],
}

/// Spring forces on three consecutive slabs (ix = s, s + 1, s + 2, in slots s mod 3, …):
/// while the springs of slab s are evaluated, slab s's forces get their last terms and
/// slabs s + 1 and s + 2 their first.
struct SlabForces {
    slab: usize,
    f: [Vec<f32>; 3],
    /// One slab-long run's spring forces, before they are added to both ends.
    run: [Vec<f32>; 3],
    /// Longest alive spring starting in the current slab.
    slab_longest: f32,
    /// Normal impulses of the wall stage, per axis, for one row.
    impulse: [Vec<f32>; 3],
}

impl SlabForces {
    fn new(ny: usize, nz: usize) -> Self {
        let slab = ny * nz;
        SlabForces {
            slab,
            f: std::array::from_fn(|_| vec![0.0; 3 * slab]),
            run: std::array::from_fn(|_| vec![0.0; slab]),
            slab_longest: 0.0,
            impulse: std::array::from_fn(|_| vec![0.0; nz]),
        }
    }

    /// Range of slab `s`'s slot holding `count` forces from `offset` within the slab.
    fn at(&self, s: usize, offset: usize, count: usize) -> std::ops::Range<usize> {
        let start = (s % 3) * self.slab + offset;
        start..start + count
    }
}

/// The springs with an even bit: each spring once, every one pointing to a later row.
const EVEN_BITS: [usize; 12] = [0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22];

/// Stages 1-3 for the slabs `slabs` (ix range), writing the back buffer `out` which covers
/// exactly those slabs. Returns the stats of their rows, in order.
fn integrate_slabs(
    dims: [usize; 3],
    slabs: std::ops::Range<usize>,
    table: &SpringTable,
    motion: &Motion,
    state: &State,
    out: RowOut<'_>,
    specials: &[Special],
) -> Vec<RowStats> {
    let [_, ny, nz] = dims;
    let mut w = SlabForces::new(ny, nz);
    let mut stats = Vec::with_capacity(slabs.len() * ny);
    for s in slabs.start.saturating_sub(2)..slabs.end {
        accumulate_springs(dims, s, table, state, &mut w);
        if s >= slabs.start {
            for iy in 0..ny {
                let row = s * ny + iy;
                let local = (s - slabs.start) * w.slab + iy * nz;
                let row_out = RowOut {
                    x: &mut out.x[local..local + nz],
                    y: &mut out.y[local..local + nz],
                    z: &mut out.z[local..local + nz],
                    vx: &mut out.vx[local..local + nz],
                    vy: &mut out.vy[local..local + nz],
                    vz: &mut out.vz[local..local + nz],
                };
                let base = row * nz;
                let lo = specials.partition_point(|p| p.particle < base);
                let hi = specials.partition_point(|p| p.particle < base + nz);
                stats.push(finish_row(
                    row,
                    iy,
                    nz,
                    motion,
                    state,
                    row_out,
                    &mut w,
                    &specials[lo..hi],
                    s,
                ));
            }
        }
        // Slab s is finished; its slot is reused for slab s + 3.
        let slot = w.at(s, 0, w.slab);
        for f in &mut w.f {
            f[slot.clone()].fill(0.0);
        }
    }
    stats
}

/// Stage 1 for one slab: every spring with an even bit that starts in slab `s`, added to
/// both of its ends.
fn accumulate_springs(
    dims: [usize; 3],
    s: usize,
    table: &SpringTable,
    state: &State,
    w: &mut SlabForces,
) {
    let nx = dims[0];
    let slab = w.slab as isize;
    let base = s * w.slab;
    let (pos, vel) = (&state.pos, &state.vel);
    // Bits of the longest length: non-negative floats order like their bits.
    let mut longest = 0u32;
    for b in EVEN_BITS {
        let ox = OFFSETS[b][0] as usize;
        if s + ox >= nx {
            continue;
        }
        // One run over the whole slab: the neighbour of slab index q through b is q + shift
        // in slab s + ox. Pairs that wrap across a row edge are not neighbours, but their
        // bit is never set, so they add zero.
        let shift = table.index_offset[b] - (ox * w.slab) as isize;
        let (lo, hi) = ((-shift).max(0), (slab - shift).min(slab));
        if lo >= hi {
            continue;
        }
        let (lo, n) = (lo as usize, (hi - lo) as usize);
        let i = base + lo..base + lo + n;
        let j0 = (i.start as isize + table.index_offset[b]) as usize;
        let j = j0..j0 + n;
        let run = SpringRun {
            xi: [&pos.x[i.clone()], &pos.y[i.clone()], &pos.z[i.clone()]],
            vi: [&vel.x[i.clone()], &vel.y[i.clone()], &vel.z[i.clone()]],
            xj: [&pos.x[j.clone()], &pos.y[j.clone()], &pos.z[j.clone()]],
            vj: [&vel.x[j.clone()], &vel.y[j.clone()], &vel.z[j]],
            alive: &state.alive[i],
        };
        let own = w.at(s, lo, n);
        let other = w.at(s + ox, (lo as isize + shift) as usize, n);
        let [rx, ry, rz] = &mut w.run;
        let [fx, fy, fz] = &mut w.f;
        let l = spring_run(
            &run,
            b as u32,
            (table.stiffness[b], table.damping[b], table.rest[b]),
            [&mut fx[own.clone()], &mut fy[own.clone()], &mut fz[own]],
            [&mut rx[..n], &mut ry[..n], &mut rz[..n]],
        );
        longest = longest.max(l);
        // A pass of its own: along z (and y) both ends can lie in the same stretch.
        for (f, r) in w.f.iter_mut().zip(&w.run) {
            subtract(&mut f[other.clone()], &r[..n]);
        }
    }
    w.slab_longest = f32::from_bits(longest);
}

fn subtract(into: &mut [f32], v: &[f32]) {
    for (a, b) in into.iter_mut().zip(v) {
        *a -= *b;
    }
}

/// Stages 2 and 3 for one row whose spring forces are complete.
#[allow(clippy::too_many_arguments)]
fn finish_row(
    row: usize,
    iy: usize,
    nz: usize,
    motion: &Motion,
    state: &State,
    mut out: RowOut<'_>,
    w: &mut SlabForces,
    specials: &[Special],
    s: usize,
) -> RowStats {
    let base = row * nz;
    let forces = w.at(s, iy * nz, nz);
    for p in specials {
        let k = forces.start + p.particle - base;
        let e = &p.force;
        let (x, v) = (state.pos.get(p.particle), state.vel.get(p.particle));
        let f = e.at(x, v);
        w.f[0][k] += f.x;
        w.f[1][k] += f.y;
        w.f[2][k] += f.z;
    }
    let r = base..base + nz;
    let (pos, vel) = (&state.pos, &state.vel);
    let [fx, fy, fz] = &w.f;
    let axes = [
        (
            &pos.x,
            &vel.x,
            &fx[forces.clone()],
            &mut *out.x,
            &mut *out.vx,
        ),
        (
            &pos.y,
            &vel.y,
            &fy[forces.clone()],
            &mut *out.y,
            &mut *out.vy,
        ),
        (&pos.z, &vel.z, &fz[forces], &mut *out.z, &mut *out.vz),
    ];
    for (axis, (x, v, f, x1, v1)) in axes.into_iter().enumerate() {
        integrate_axis(motion, axis, &x[r.clone()], &v[r.clone()], f, x1, v1);
    }
    for p in specials.iter().filter(|p| p.pinned) {
        let (k, i) = (p.particle - base, p.particle);
        out.x[k] = pos.x[i];
        out.y[k] = pos.y[i];
        out.z[k] = pos.z[i];
        out.vx[k] = 0.0;
        out.vy[k] = 0.0;
        out.vz[k] = 0.0;
    }
    collide_walls(motion, &mut out, &mut w.impulse);
    row_stats(
        &out,
        [&pos.x[r.clone()], &pos.y[r.clone()], &pos.z[r]],
        w.slab_longest,
    )
}

/// Two runs of particles of equal length: `i` and its neighbours `j` through one bit.
struct SpringRun<'a> {
    xi: [&'a [f32]; 3],
    vi: [&'a [f32]; 3],
    xj: [&'a [f32]; 3],
    vj: [&'a [f32]; 3],
    alive: &'a [u32],
}

/// The innermost loop: the force on `i` of each spring of one direction over a run, added
/// to `own` and kept in `run` for the other end (which gets its negation); returns the
/// bits of the longest alive spring (non-negative floats order like their bits, and an
/// integer maximum vectorizes). Written branch-free over equal length slices so that it
/// vectorizes.
#[inline(always)]
fn spring_run(
    r: &SpringRun<'_>,
    bit: u32,
    (k, c, rest): (f32, f32, f32),
    own: [&mut [f32]; 3],
    run: [&mut [f32]; 3],
) -> u32 {
    let n = r.alive.len();
    let [xi, yi, zi] = r.xi.map(|a| &a[..n]);
    let [vxi, vyi, vzi] = r.vi.map(|a| &a[..n]);
    let [xj, yj, zj] = r.xj.map(|a| &a[..n]);
    let [vxj, vyj, vzj] = r.vj.map(|a| &a[..n]);
    let [fx, fy, fz] = own.map(|a| &mut a[..n]);
    let [rx, ry, rz] = run.map(|a| &mut a[..n]);
    let mut longest = 0u32;
    for t in 0..n {
        let dx = xj[t] - xi[t];
        let dy = yj[t] - yi[t];
        let dz = zj[t] - zi[t];
        let len = (dx * dx + dy * dy + dz * dz).sqrt();
        let alive = (r.alive[t] >> bit) & 1 != 0;
        let inv = if alive && len > 0.0 { 1.0 / len } else { 0.0 };
        let closing = (vxj[t] - vxi[t]) * dx + (vyj[t] - vyi[t]) * dy + (vzj[t] - vzi[t]) * dz;
        let along = (k * (len - rest) + c * (closing * inv)) * inv;
        let (gx, gy, gz) = (along * dx, along * dy, along * dz);
        fx[t] += gx;
        fy[t] += gy;
        fz[t] += gz;
        rx[t] = gx;
        ry[t] = gy;
        rz[t] = gz;
        longest = longest.max(if alive { len.to_bits() } else { 0 });
    }
    longest
}

/// Stage 2 for one axis of one row (the axes are independent).
fn integrate_axis(
    m: &Motion,
    axis: usize,
    x: &[f32],
    v: &[f32],
    f: &[f32],
    x1: &mut [f32],
    v1: &mut [f32],
) {
    let n = x.len();
    let (v, f, x1, v1) = (&v[..n], &f[..n], &mut x1[..n], &mut v1[..n]);
    let (g, wind, h, inv_m, dm) = (
        m.gravity[axis],
        m.wind[axis],
        m.h,
        m.inv_mass,
        m.drag_over_mass,
    );
    match m.integrator {
        Integrator::SymplecticEuler => {
            for t in 0..n {
                let a = f[t] * inv_m + g - dm * (v[t] - wind);
                let vn = v[t] + a * h;
                v1[t] = vn;
                x1[t] = x[t] + vn * h;
            }
        }
        Integrator::Paper => {
            let half_h2 = 0.5 * h * h;
            for t in 0..n {
                let a = f[t] * inv_m + g - dm * (v[t] - wind);
                x1[t] = x[t] + v[t] * h + a * half_h2;
                v1[t] = v[t] + a * h;
            }
        }
    }
}

/// Stage 3 for one row: clamp into the room, reflect the normal velocity, then friction.
fn collide_walls(m: &Motion, out: &mut RowOut<'_>, impulse: &mut [Vec<f32>; 3]) {
    let e = m.restitution;
    let [ix, iy, iz] = impulse;
    let axes = [
        (&mut *out.x, &mut *out.vx, ix, m.room.min.x, m.room.max.x),
        (&mut *out.y, &mut *out.vy, iy, m.room.min.y, m.room.max.y),
        (&mut *out.z, &mut *out.vz, iz, m.room.min.z, m.room.max.z),
    ];
    // Normal impulse (per unit mass) of each axis' bounce, for the friction below.
    for (x, v, impulse, lo, hi) in axes {
        let n = x.len();
        let (v, impulse) = (&mut v[..n], &mut impulse[..n]);
        for t in 0..n {
            let p = x[t];
            let hit = (p < lo && v[t] < 0.0) || (p > hi && v[t] > 0.0);
            x[t] = p.max(lo).min(hi);
            impulse[t] = if hit { (1.0 + e) * v[t].abs() } else { 0.0 };
            v[t] = if hit { -e * v[t] } else { v[t] };
        }
    }
    if m.friction > 0.0 {
        let n = out.x.len();
        let (vx, vy, vz) = (&mut out.vx[..n], &mut out.vy[..n], &mut out.vz[..n]);
        let imp = impulse.each_ref().map(|v| &v[..n]);
        friction(m.friction, imp[0], &mut *vy, &mut *vz);
        friction(m.friction, imp[1], &mut *vx, &mut *vz);
        friction(m.friction, imp[2], &mut *vx, &mut *vy);
    }
}

/// Coulomb friction of one bounce: the tangential velocity (a, b) shrinks by μ times the
/// normal impulse, and stops rather than reverses.
fn friction(mu: f32, impulse: &[f32], a: &mut [f32], b: &mut [f32]) {
    let n = impulse.len();
    let (a, b) = (&mut a[..n], &mut b[..n]);
    for t in 0..n {
        let tangential = (a[t] * a[t] + b[t] * b[t]).sqrt();
        let loss = mu * impulse[t];
        let keep = if tangential > loss {
            1.0 - loss / tangential
        } else {
            0.0
        };
        let keep = if impulse[t] > 0.0 { keep } else { 1.0 };
        a[t] *= keep;
        b[t] *= keep;
    }
}

/// Bounds, largest move and finiteness of a row, written so that the reductions vectorize:
/// minima and maxima over eight lanes, integer maxima and ORs on the bits of
/// non-negative floats.
fn row_stats(out: &RowOut<'_>, old: [&[f32]; 3], longest: f32) -> RowStats {
    let n = out.x.len();
    let (x, y, z) = (&out.x[..n], &out.y[..n], &out.z[..n]);
    let (vx, vy, vz) = (&out.vx[..n], &out.vy[..n], &out.vz[..n]);
    let [ox, oy, oz] = old.map(|a| &a[..n]);
    const EXPONENT: u32 = 0x7f80_0000; // all ones: infinite or NaN
    let non_finite = |v: f32| u32::from(v.to_bits() & EXPONENT == EXPONENT);
    let (mut moved2, mut bad) = (0u32, 0u32);
    for t in 0..n {
        let (dx, dy, dz) = (x[t] - ox[t], y[t] - oy[t], z[t] - oz[t]);
        let d2 = dx * dx + dy * dy + dz * dz;
        moved2 = moved2.max(d2.to_bits());
        bad |= non_finite(d2) | non_finite(vx[t]) | non_finite(vy[t]) | non_finite(vz[t]);
    }
    let (lo_x, hi_x) = min_max(x);
    let (lo_y, hi_y) = min_max(y);
    let (lo_z, hi_z) = min_max(z);
    RowStats {
        bounds: RowBounds {
            min: Vec3::new(lo_x, lo_y, lo_z),
            max: Vec3::new(hi_x, hi_y, hi_z),
        },
        longest_spring: longest,
        largest_move: f32::from_bits(moved2).sqrt(),
        finite: bad == 0,
    }
}

/// Smallest and largest value, eight lanes at a time.
fn min_max(v: &[f32]) -> (f32, f32) {
    const L: usize = 8;
    let mut lo = [f32::INFINITY; L];
    let mut hi = [f32::NEG_INFINITY; L];
    let chunks = v.chunks_exact(L);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..L {
            lo[l] = lo[l].min(c[l]);
            hi[l] = hi[l].max(c[l]);
        }
    }
    let fold = |init: f32, lanes: &[f32], f: fn(f32, f32) -> f32| {
        lanes.iter().chain(rest).copied().fold(init, f)
    };
    (
        fold(f32::INFINITY, &lo, f32::min),
        fold(f32::NEG_INFINITY, &hi, f32::max),
    )
}
