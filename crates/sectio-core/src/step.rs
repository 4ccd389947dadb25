//! The physics step on the CPU, parallel over rows of particles with rayon.
//!
//! # Stages, in order (one *integration*; a step is `substeps` of them)
//!
//! 1. `accumulate_springs`: Hooke force k·(L − L₀) plus damping c·((v_j − v_i)·dir) along
//!    each alive spring, gathered by each particle from its 24 neighbours (no atomics, no
//!    scatter: every particle writes only itself).
//! 2. `integrate`: gravity, air drag −drag·(v − wind), external forces; then the paper's
//!    scheme or symplectic Euler ([`Integrator`]); pinned particles keep their place.
//! 3. `collide_walls`: a particle past a wall is put back on it; its normal velocity is
//!    reflected with the restitution and its tangential velocity reduced by Coulomb
//!    friction μ·(1 + e)·|v_n| (the impulse of the bounce), never reversed. No particle ever
//!    ends a step outside the room.
//!
//! # Method and decisions
//!
//! The state is struct-of-arrays and z is the contiguous axis, so for a row of particles
//! (ix, iy) and one spring direction b the neighbours form another contiguous run shifted
//! by a constant: stage 1 is, per bit, a straight loop over two runs of the same length
//! which LLVM turns into SIMD (16 lanes with AVX-512). The three stages run per row while
//! the row is in L1 cache, reading the front buffer and writing the back buffer (Jacobi
//! style), which is what makes the result independent of the order rows are processed
//! in: bit-identical for any number of threads.
//!
//! The same pass records, per row, the bounds of the new positions, the longest alive
//! spring and the largest displacement; from these the cut finds the rows near the blade
//! and a bound of every spring's length without another pass over the lattice.

use glam::Vec3;
use rayon::prelude::*;

use crate::lattice::{Lattice, OFFSETS, kind_of_bit};
use crate::params::{Integrator, Params, Room};
use crate::state::{RowBounds, State, Vec3s, flags};

/// A force applied to one particle during the next step [N].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExternalForce {
    pub particle: u32,
    pub force: Vec3,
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

/// Per-row scratch: force and longest-spring accumulators.
struct RowScratch {
    fx: Vec<f32>,
    fy: Vec<f32>,
    fz: Vec<f32>,
    longest: Vec<f32>,
}

impl RowScratch {
    fn new(n: usize) -> Self {
        RowScratch {
            fx: vec![0.0; n],
            fy: vec![0.0; n],
            fz: vec![0.0; n],
            longest: vec![0.0; n],
        }
    }
}

/// A particle that needs more than the plain update: pinned, or pushed by a force.
#[derive(Clone, Copy, Debug)]
struct Special {
    particle: usize,
    force: Vec3,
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
        let nz = lattice.row_len();
        let dims = lattice.dims;
        let np = &mut self.next_pos;
        let nv = &mut self.next_vel;
        let rows = (
            np.x.par_chunks_mut(nz),
            np.y.par_chunks_mut(nz),
            np.z.par_chunks_mut(nz),
            nv.x.par_chunks_mut(nz),
            nv.y.par_chunks_mut(nz),
            nv.z.par_chunks_mut(nz),
        );
        rows.into_par_iter()
            .enumerate()
            .with_min_len(4)
            .map_init(
                || RowScratch::new(nz),
                |scratch, (row, (x, y, z, vx, vy, vz))| {
                    let out = RowOut {
                        x,
                        y,
                        z,
                        vx,
                        vy,
                        vz,
                    };
                    let base = row * nz;
                    let lo = specials.partition_point(|s| s.particle < base);
                    let hi = specials.partition_point(|s| s.particle < base + nz);
                    step_row(
                        dims,
                        row,
                        table,
                        motion,
                        state,
                        out,
                        scratch,
                        &specials[lo..hi],
                    )
                },
            )
            .collect_into_vec(&mut self.stats);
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
            force: Vec3::ZERO,
            pinned: true,
        })
        .collect();
    for e in external {
        let i = e.particle as usize;
        if i < state.len() {
            list.push(Special {
                particle: i,
                force: e.force,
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

#[allow(clippy::too_many_arguments)]
fn step_row(
    dims: [usize; 3],
    row: usize,
    table: &SpringTable,
    motion: &Motion,
    state: &State,
    mut out: RowOut<'_>,
    scratch: &mut RowScratch,
    specials: &[Special],
) -> RowStats {
    let nz = dims[2];
    let base = row * nz;
    accumulate_springs(dims, row, table, state, scratch);
    for s in specials {
        let k = s.particle - base;
        scratch.fx[k] += s.force.x;
        scratch.fy[k] += s.force.y;
        scratch.fz[k] += s.force.z;
    }
    let r = base..base + nz;
    let (pos, vel) = (&state.pos, &state.vel);
    let axes = [
        (&pos.x, &vel.x, &scratch.fx, &mut *out.x, &mut *out.vx),
        (&pos.y, &vel.y, &scratch.fy, &mut *out.y, &mut *out.vy),
        (&pos.z, &vel.z, &scratch.fz, &mut *out.z, &mut *out.vz),
    ];
    for (axis, (x, v, f, x1, v1)) in axes.into_iter().enumerate() {
        integrate_axis(motion, axis, &x[r.clone()], &v[r.clone()], f, x1, v1);
    }
    for s in specials.iter().filter(|s| s.pinned) {
        let (k, i) = (s.particle - base, s.particle);
        out.x[k] = pos.x[i];
        out.y[k] = pos.y[i];
        out.z[k] = pos.z[i];
        out.vx[k] = 0.0;
        out.vy[k] = 0.0;
        out.vz[k] = 0.0;
    }
    collide_walls(motion, &mut out, scratch);
    row_stats(
        &out,
        [&pos.x[r.clone()], &pos.y[r.clone()], &pos.z[r]],
        &scratch.longest,
    )
}

/// Stage 1 for one row: spring forces into `scratch.f*`, longest alive spring per particle
/// into `scratch.longest`.
fn accumulate_springs(
    dims: [usize; 3],
    row: usize,
    table: &SpringTable,
    state: &State,
    scratch: &mut RowScratch,
) {
    let [nx, ny, nz] = dims.map(|d| d as i32);
    let (ix, iy) = (row as i32 / ny, row as i32 % ny);
    let base = row * nz as usize;
    scratch.fx.fill(0.0);
    scratch.fy.fill(0.0);
    scratch.fz.fill(0.0);
    scratch.longest.fill(0.0);
    let (pos, vel) = (&state.pos, &state.vel);
    for (b, [ox, oy, oz]) in OFFSETS.iter().copied().enumerate() {
        let (jx, jy) = (ix + ox, iy + oy);
        if jx < 0 || jx >= nx || jy < 0 || jy >= ny {
            continue;
        }
        // The run of particles whose neighbour through b is inside the row's z range.
        let lo = (-oz).max(0) as usize;
        let hi = (nz - oz.max(0)).max(0) as usize;
        if lo >= hi {
            continue;
        }
        let i = base + lo..base + hi;
        let j0 = (i.start as isize + table.index_offset[b]) as usize;
        let j = j0..j0 + (hi - lo);
        let run = SpringRun {
            xi: [&pos.x[i.clone()], &pos.y[i.clone()], &pos.z[i.clone()]],
            vi: [&vel.x[i.clone()], &vel.y[i.clone()], &vel.z[i.clone()]],
            xj: [&pos.x[j.clone()], &pos.y[j.clone()], &pos.z[j.clone()]],
            vj: [&vel.x[j.clone()], &vel.y[j.clone()], &vel.z[j]],
            alive: &state.alive[i],
        };
        let f = [
            &mut scratch.fx[lo..hi],
            &mut scratch.fy[lo..hi],
            &mut scratch.fz[lo..hi],
        ];
        spring_run(
            &run,
            b as u32,
            table.stiffness[b],
            table.damping[b],
            table.rest[b],
            f,
            &mut scratch.longest[lo..hi],
        );
    }
}

/// Two runs of particles of equal length: `i` and its neighbours `j` through one bit.
struct SpringRun<'a> {
    xi: [&'a [f32]; 3],
    vi: [&'a [f32]; 3],
    xj: [&'a [f32]; 3],
    vj: [&'a [f32]; 3],
    alive: &'a [u32],
}

/// The innermost loop: one spring direction over a run. Written branch-free over equal
/// length slices so that it vectorizes.
#[inline(always)]
fn spring_run(
    r: &SpringRun<'_>,
    bit: u32,
    k: f32,
    c: f32,
    rest: f32,
    f: [&mut [f32]; 3],
    longest: &mut [f32],
) {
    let n = r.alive.len();
    let [xi, yi, zi] = r.xi.map(|a| &a[..n]);
    let [vxi, vyi, vzi] = r.vi.map(|a| &a[..n]);
    let [xj, yj, zj] = r.xj.map(|a| &a[..n]);
    let [vxj, vyj, vzj] = r.vj.map(|a| &a[..n]);
    let [fx, fy, fz] = f;
    let (fx, fy, fz, longest) = (&mut fx[..n], &mut fy[..n], &mut fz[..n], &mut longest[..n]);
    for t in 0..n {
        let dx = xj[t] - xi[t];
        let dy = yj[t] - yi[t];
        let dz = zj[t] - zi[t];
        let len = (dx * dx + dy * dy + dz * dz).sqrt();
        let alive = (r.alive[t] >> bit) & 1 != 0;
        let inv = if alive && len > 0.0 { 1.0 / len } else { 0.0 };
        let closing = (vxj[t] - vxi[t]) * dx + (vyj[t] - vyi[t]) * dy + (vzj[t] - vzi[t]) * dz;
        let along = (k * (len - rest) + c * (closing * inv)) * inv;
        fx[t] += along * dx;
        fy[t] += along * dy;
        fz[t] += along * dz;
        longest[t] = longest[t].max(if alive { len } else { 0.0 });
    }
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
fn collide_walls(m: &Motion, out: &mut RowOut<'_>, scratch: &mut RowScratch) {
    let e = m.restitution;
    // The fx/fy/fz scratch is free now: reuse it for the normal impulse (per unit mass) of
    // each axis' bounce.
    let axes = [
        (
            &mut *out.x,
            &mut *out.vx,
            &mut scratch.fx,
            m.room.min.x,
            m.room.max.x,
        ),
        (
            &mut *out.y,
            &mut *out.vy,
            &mut scratch.fy,
            m.room.min.y,
            m.room.max.y,
        ),
        (
            &mut *out.z,
            &mut *out.vz,
            &mut scratch.fz,
            m.room.min.z,
            m.room.max.z,
        ),
    ];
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
        let imp = [&scratch.fx[..n], &scratch.fy[..n], &scratch.fz[..n]];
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

fn row_stats(out: &RowOut<'_>, old: [&[f32]; 3], longest: &[f32]) -> RowStats {
    let n = out.x.len();
    let mut min = Vec3::splat(f32::INFINITY);
    let mut max = Vec3::splat(f32::NEG_INFINITY);
    let mut moved2 = 0.0f32;
    let mut finite = true;
    for t in 0..n {
        let p = Vec3::new(out.x[t], out.y[t], out.z[t]);
        min = min.min(p);
        max = max.max(p);
        let d = p - Vec3::new(old[0][t], old[1][t], old[2][t]);
        moved2 = moved2.max(d.length_squared());
        finite &= out.vx[t].is_finite()
            && out.vy[t].is_finite()
            && out.vz[t].is_finite()
            && d.is_finite();
    }
    RowStats {
        bounds: RowBounds { min, max },
        longest_spring: longest.iter().copied().fold(0.0, f32::max),
        largest_move: moved2.sqrt(),
        finite,
    }
}
