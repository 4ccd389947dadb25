//! The physics step on the CPU, parallel over rows of particles with rayon.
//!
//! # Stages, in order (one *integration*; a step is `solver.integrations` of them (the scene key `substeps`))
//!
//! [`Stage::ORDER`] is the one list both engines follow; the same names label the GPU's
//! passes.
//!
//! 1. [`Stage::Forces`] (`accumulate_springs`, then body and external forces in
//!    `finish_row`): Hooke force k·(L − L₀) plus damping c·((v_j − v_i)·dir) along each
//!    alive spring, times the spring's share of its cells (`params.rs`), evaluated once
//!    per spring and added to both ends (Newton's third law);
//!    gravity, air drag −drag·(v − wind) and [`ExternalForce`]s. **A new force goes here.**
//! 2. [`Stage::Integrate`] (`integrate_axis`): the paper's scheme or symplectic Euler
//!    ([`Integrator`]) with each particle's own mass; pinned particles keep their place.
//!    [`Integrator::Vbd`] replaces stages 1, 2 and the walls by its implicit solve
//!    (`step/vbd.rs`); the stages after them run as they do here.
//! 3. [`Stage::Constraints`]: position-level constraints, as
//!    [`PositionStage`]s in [`Slot::Constraints`] (none are built in yet).
//! 4. [`Stage::Collisions`] (`collide_walls`, then the [`PositionStage`]s in
//!    [`Slot::Collisions`], then the particle contacts ([`crate::contact`]: they look
//!    only at the particles that can touch, so they too run after the fused pass), then
//!    the blades inside the body as obstacles,
//!    [`crate::obstacle`], which look only at the particles a blade has passed, so they
//!    run after the fused pass too): a particle past
//!    a wall is put back on it; its normal velocity is reflected with the restitution (none
//!    below [`resting_speed`]: a resting contact) and
//!    its tangential velocity reduced by Coulomb friction μ·(1 + e)·|v_n| (the impulse of
//!    the bounce), never reversed. No particle ever ends a step outside the room.
//!
//! # Decision: fused when nothing sits in the slots
//!
//! With no position stage registered (every scene today), stages 1, 2 and 4 run in one
//! pass per row while the row is in cache: the fast path, measured with `sectio bench`.
//! A registered stage needs every particle's new position before it runs, so the step then
//! splits: stages 1-2 for all rows, the constraint stages, the walls for all rows, the
//! collision stages, and the row statistics. Both orders give bit-identical results when
//! the stages do nothing (tested), so a stage costs only its own work and one extra pass.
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
//! inside the spring loop). Both ends are added in the one loop: springs to a later slab
//! (half of them) into the two slabs' slots, which never overlap; the springs within a
//! slab (the y and z bits, whose two ends can lie in one stretch) into their own buffer
//! for the other ends, added to the slab's forces once all its bits are done (before
//! 25 December 2026 they were stored per bit and subtracted in a pass of their own, per
//! run: see the probes of that day). Measured on a 2-core AMD EPYC (Zen 2), `sectio
//! bench --size 100`, alternating binaries (4 rounds, README "Speed"): that fusion, the
//! walls' loop written with `&`/`|` (its `&&` had compiled to masked loads and stores,
//! microcoded on Zen 2) and the row bounds on integer keys (`min_max`) took 2 threads
//! from a median of 30.9 to 38.4 M particle-steps/s. Tried and dropped there: tiling the
//! slab runs to fit L1/L2 (no change: 30³ runs as fast per particle as 100³, so the loop
//! is not bound by memory) and 1/√x by
//! Newton steps in place of the square root and the division (13 % slower; removing the
//! square root altogether changed nothing, so the loop is bound by its loads and stores).
//! Measured again on 2026-12-22 with the lattice at 100³, one thread, taking turns: the
//! square root and the division both removed (a wrong force, for timing only): 39.1 /
//! 37.6 / 39.6 against 40.0 / 36.3 / 40.0 M/s; the 12 bits walked tile by tile (128 to
//! 2048 places, all bits on one tile before the next, so that a tile's streams stay in
//! L1): 28-41 M/s either way, within the noise of the machine that day.
//! Measured on 23 December 2026 and dropped: fused multiply-adds (`f32::mul_add`, vfmadd
//! with FMA) for the length, the closing rate, the force and both ends' sums, 76 of them
//! in the kernels: one thread at 100³, taking turns, 38.6 / 32.5 / 37.2 against 31.5 /
//! 37.7 / 38.8 M/s, no gain to tell from the noise, and the results would differ between
//! builds with and without FMA (a software `fma` costs tens of nanoseconds).
//! Also dropped: a particle-major pass (eight particles at a time, their own ends loaded
//! once and summed in registers over all 12 directions, the other ends updated in place:
//! half the loads and stores per spring, yet 14.5 against 18.5 M/s on one thread, the two
//! binaries alternating in one run, and
//! slower still with the z-neighbours' terms moved between lanes in registers), and the
//! in-slab directions fused in blocks of `shift` particles (no change).
//! Where the arrays lie matters as much: each per-particle array starts at its own
//! cache line of a page (`crate::alloc`, the programs' allocator), since with all of
//! them at the same offset the spring loop's dozen streams share a few L1 sets, and on
//! lattices whose sizes are powers of two its neighbours' streams too: 64³ and 128³ ran
//! at 0.6 to 0.7× the speed of 100³ per particle before, and as fast after.
//! In a shape (`crate::shape`, and the padding of a box narrower than the grid), only the
//! places that hold particles are stepped: the spring loop runs over each slab's runs of
//! them (each row's span from its first particle to its last, widened to whole chunks of
//! `LANES`, paired with its neighbour row's and joined where both go on: `runs_of_bit` in
//! `step/layout.rs`), and the
//! per-row stages over the row's span likewise widened (`row_places`); the absent
//! places beyond are copied into the back buffer as they are. The kernel
//! (`spring_lanes`) takes the runs of one bit in one call, with each slice it writes a
//! separate argument: called once per run, or with the slices it writes in arrays, the
//! compiler checked at every run's start whether they overlap the slices read (the
//! `noalias` of separate `&mut` arguments spares that), which made a run's setup cost
//! more than the places it skipped (the sphere below at 2.4 to 2.8× a box). Measured with
//! `sectio bench --shapes` (a sphere in its grid, 55 % present), the binaries before and
//! after taking turns, 3 rounds (2026-12-22, 2-core Zen 2): the sphere's cost per present
//! particle against a box's went from 1.60 / 1.53 / 1.67× to 1.48 / 1.43 / 1.47× on one
//! thread (`--size 100`; the sphere 24 → 28 M particle-steps/s) and from 1.66 / 1.64 /
//! 1.65× to 1.46 / 1.52 / 1.44× on two (45-48 → 51-53 M/s); at `--size 80`, one thread,
//! 1.75-1.78× to 1.50-1.56×. Boxes are stepped as before (one run per slab and bit;
//! `--size 100` within the noise), and the results are bit-identical: a skipped place
//! added exactly zero. Tried on the way and dropped: a test per chunk of eight inside
//! one loop over the slab (no compiler here turned that loop into SIMD: 4-6× slower),
//! runs joined across gaps of 8 to 64 absent places (no gain), and stage 2 and the walls
//! over the slab's runs instead of row by row (1.45 / 1.48 / 1.42× against 1.40 / 1.44 /
//! 1.45×, the box unchanged: the per-row calls cost nothing measurable). What is left is the
//! widened ends of a row's run and a run's setup, at rows of ~50 particles: a layout with
//! no absent places (bricks, or rows packed per slab) would be needed for 1×. Profiled
//! on 23 December 2026 (perf, one thread, 800 steps of each): per present particle the
//! spring loop costs the sphere 29.6 ns against the box's 22.0 (9.4 % of its places are
//! widening, and its 6,038 runs cost ~85 cycles each per bit), the per-row and per-slab
//! work (the runs' lists, the force ring's clearing, the absent places' copy) ~6 ns more.
//! Clearing only the slab's runs in the force ring (in the lattice's order then; a packed
//! slab's places alone are cleared since, below) and holding the widened ends without
//! scanning their flags: sphere 26.0 / 26.4 / 27.6 against 22.4 / 27.3 / 27.5 M/s, within
//! the noise, not kept.
//! Measured on 24 December 2026 with grids that isolate the cost (a 100³ grid with every
//! row half present, 49 absent places after each row's 51: 1.70× a box per present
//! particle; every slab half present in whole rows, one run per slab: 1.07-1.10×; a
//! cube voxelised into the whole grid: 0.99-1.04×): the cost is in the runs, ~120 cycles
//! per run and bit in `spring_lanes`, and not in its loop's set-up (a kernel over
//! fixed chunks of eight with no remainder loop to set up ran no faster, and the samples
//! fall on the same vector instructions in the same proportions for box and sphere);
//! what is left points to the memory a run's ends touch. So a slab's runs are now walked
//! in tiles of at most `TILE_PLACES` (2,048) places, all twelve bits over one tile before
//! the next, while its data is in L2: one thread, 15 repetitions taking turns, the sphere
//! 35.6 → 33.2 ns per present particle-step at best (medians 38.8 → 36.4) and the half
//! rows 42.9 → 38.6 (medians 47.7 → 42.0); `sectio bench --shapes --size 100 --threads
//! 1`, the binaries taking turns, 4 rounds: sphere 26.8 / 28.8 /
//! 28.4 / 28.3 → 28.0 / 30.2 / 29.8 / 29.7 M particle-steps/s, 1.41-1.45× → 1.37-1.38×
//! the box (tiles of 1024 and 4096 places measured the same). A box's slab is one run,
//! one tile: stepped as before. Holding the widened ends as two ranges rather than by
//! their flags: no change, not kept. A particle's terms still arrive in an order fixed by
//! the lattice and its shape alone, so any number of threads gives the same bits.
//! Two more probes on 24 December 2026 (one thread, 5 repetitions taking turns): with a
//! row's gap joined into the runs, so that each slab of the half-present rows is one run
//! over every place, the step costs per place stepped what a box's does (1M places:
//! 24-26 ms a step against the box's 25-28), while in runs of 56 places they cost ~1.5×
//! as much per place stepped (42 ns per present particle, 38 per place): the time
//! follows the memory the rows span more than the places stepped. Prefetching each next
//! run's first line of every stream at a run's start gained nothing (sphere 38.9 / 38.9
//! / 39.3 ns at best against 38.7 / 36.3 / 39.9): the measurements point less to a run's
//! first misses than to the lines its gaps bring along, hence the packed layout above as
//! the way to 1×.
//! Two probes on 25 December 2026 (one thread, 100³, taking turns) say where that layout
//! must live. A box of 100 × 100 × 56 stepped with one run per row rather than per slab,
//! its rows touching in memory: 26.1 against 24.6 ns per particle-step at best (medians
//! 27.8 and 28.4), so rows as runs cost nothing where no gaps lie between them. Then the
//! step packed each slab's rows itself (positions, velocities, bits and shares gathered
//! once per slab into contiguous buffers, the twelve bits run over them with a shift per
//! row): the spring loop fell to about the box's cost per present particle, but the
//! gather, the first touch of each row's lines, took 16 % of the sphere's step, and
//! `sectio bench --shapes --size 100 --threads 1` gave 1.54 / 1.43 / 1.44× the box
//! against 1.46 / 1.46 / 1.44× before (skipping the shares' gather, for timing only:
//! ~1.3×). Not kept: the cost is reading rows scattered through the lattice, wherever it
//! is paid, so the particles must be stored packed for 1×.
//!
//! # Decision: a shape stepped packed, by the engine
//!
//! So the step runs over a `Layout` (`step/layout.rs`): for every row, the stretch of
//! the arrays it owns and the z of its places there. The lattice's own order is one layout;
//! the other packs each row's places one after the other, and the CPU engine keeps a
//! shape's particles so between steps, written back into the `State` at `sync` and before
//! a cut (the GPU engine's mirror rule), while the cut, pieces, surfaces, outputs and the
//! GPU keep the lattice's index. A step with blades inside the body, position stages or
//! VBD runs in the lattice's order. Tiles count the rows' spans, not the memory they
//! cover, so both layouts give every particle its terms in the same order: the same
//! numbers (tested, `tests/packed.rs`). Measured on 25 December 2026 (2-core Zen 2,
//! `sectio bench --shapes --size 100`, the binaries taking turns): one thread 1.42 / 1.37
//! / 1.44× a box per present particle before, 1.13 / 1.11 / 1.15× packed (the sphere
//! 26.3-29.3 → 32.6-33.7 M particle-steps/s); two threads 1.37 / 1.36× → 1.09 / 1.14×.
//! Each slab's runs made once with the packed layout (`SlabRuns`; finding them each step
//! was a tenth of the organ's step in perf): 1.07-1.12× → 1.05-1.08× on a noisy day (4
//! rounds). Rows packed to their exact spans, not widened to `LANES`: no faster (1.19 /
//! 1.33× in two rounds against 1.14 / 1.14×), and the rows' bounds would then differ
//! between the layouts, so not kept.
//! Probes of 25 December 2026, later (one thread, the box and the sphere each stepped alone
//! in turn, 4 rounds of 5 repetitions, the median and best of each; the sphere's cost per
//! present particle over the box's): a row's places now start at its first particle
//! (`row_places`), so only its last chunk is widened: 556,349 places for the sphere's
//! 531,118 particles, where chunks aligned in z had 580,340; 1.060 (best 1.063) against
//! 1.084 (1.083), within the noise, kept for the memory and the tighter row bounds
//! (`sectio bench --shapes --size 100` itself, taking turns, 5 repetitions: 1.089 / 1.082
//! / 1.092× against 1.094 / 1.087 / 1.103× on one thread, 1.071 / 1.059× against 1.094 /
//! 1.079× on two).
//! Dropped: runs over the exact spans with the last chunk done again under a mask (the
//! lanes done already adding nothing): 2.2×, not understood (loads of lines just stored
//! by the overlapping chunk are the suspect);
//! the same with the per-row stages over exact spans too, their scalar ends: 1.17×; the
//! kernel written as fixed chunks of eight: 1.09× against 1.06×; each run's 24 bounds
//! checks hoisted to two: no change (1.07 against 1.05×). Under perf the two cost the same
//! per present particle (1.01×, the stepping thread's samples), unprofiled 1.05-1.09×.
//! Then (same day) the in-slab springs' other ends into a buffer of their own, added once
//! per slab, where they had been stored per bit and subtracted per run, and the force
//! ring cleared over a slab's places only (not the grid's): `sectio bench --shapes --size
//! 100 --threads 1`, 8 rounds taking turns, medians: sphere 33.3 → 34.9 M particle-steps/s,
//! box 35.1 → 35.6, the sphere 1.081 → 1.058× the box per present particle (its ratios
//! 0.98-1.09). The other ends' terms are summed in another order: the results changed
//! in their rounding (the golden hash re-minted). What is left is about the widening:
//! the sphere steps 4.75 % more places than it has particles, the kernel's whole chunks
//! of eight at the rows' ends; per place stepped it costs what the box does. Rows widened
//! to chunks of four instead (their ends then done one by one, scalar): 1.17× against
//! 1.09× in 6 rounds, so a narrower tail would need a kernel of its own for the last four
//! places, which could at best halve the widening's cost (≈1.03×).
//! Both tried on 25 December 2026, later, and dropped (`sectio bench --shapes --size 100`,
//! the binaries taking turns, medians): that kernel for the last four places (rows
//! stored as before, the springs run to their span widened to fours only, the last four
//! done as one call of known length, which LLVM compiled to 128-bit vectors) made the
//! sphere slower, 1.16× the box against 1.04× in 10 rounds on one thread (34.5 → 24.9 M
//! particle-steps/s; half-width stores read back by the next bit's full-width loads are
//! the suspect, as for the overlapping chunks above); and the chunks of slabs below cut
//! at equal places rather than equal slabs: two threads, 8 rounds, 1.124× against
//! 1.087× (a sphere's load is symmetric, so the halves were balanced already, and the
//! cuts moved to fuller slabs, whose springs each chunk evaluates again).
//! Work is split into chunks of whole x-slabs. A chunk walks its slabs in order with the
//! forces of three slabs in a ring: the springs of slab s finish slab s's forces and
//! start those of s + 1 and s + 2, so slab s is integrated and written out (to the back
//! buffer: Jacobi style) as soon as its springs are done, while it is still in cache. A
//! chunk first evaluates, of the two slabs before it, the springs that reach into its own
//! slabs (`reach` in `accumulate_springs`: six of the twelve even bits of the slab just
//! before, one of the slab before that), keeping only what they push into its own slabs.
//! Every particle thus receives its terms in the same order (slabs, tiles, bits, rows
//! ascending, then the sum of its in-slab springs' other ends) whatever the chunking, so
//! the result is bit-identical for any number of threads. Until 25 December 2026 a chunk
//! evaluated all the springs of those two slabs: 24 slab-bits for each chunk after the
//! first, now 7, which with two threads (four chunks) was 6 % of a 100³ box's springs
//! and is now 1.75 %, and on 16 threads (32 chunks of three slabs or four) had been 62 %
//! and is now 18 %. Measured on the 2-core Zen 2, `sectio bench --size 100`, the binaries
//! taking turns, 8 rounds: two threads 47.8 → 51.0 M particle-steps/s (medians; best 51.7
//! → 54.5), one thread 27.9 → 28.5 (a noisy day: 24-36); the same bits (tested on 1, 2
//! and 3 threads).
//!
//! The same pass records, per row, the bounds of the new positions, the longest alive
//! spring and the largest displacement; from these the cut finds the rows near the blade
//! and a bound of every spring's length without another pass over the lattice.

use glam::Vec3;
use rayon::prelude::*;

use crate::contact::{Candidates, ContactSolver, Placed};
use crate::cut::reach_bound;
use crate::lattice::{BITS, Lattice, OFFSETS, SpringKind, kind_of_bit, rest_factor};
use crate::obstacle::{Obstacle, apply_obstacles};
use crate::params::{Integrator, Params, Room};
use crate::state::{RowBounds, SpringShares, State, Vec3s, flags};

mod layout;
mod vbd;
pub(crate) use layout::{Layout, PackedState};
use layout::{RowSlot, Run, row_places, runs_of_bit, tile_of};
pub use vbd::{VBD_MAX_SPEED, vbd_scratch_bytes, vbd_travel_bound};

/// A force on one particle during the next step: a constant part plus, for the grab tool,
/// a damped spring to a target, evaluated at every integration from the particle's own
/// position and velocity (so a stiff pull stays stable however seldom the target moves):
/// `force + stiffness·(target − x) − damping·v` \[N\].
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

    /// The grab tool's pull (the viewer's drag, Python's `pull`): a spring of `strength`
    /// [N/m per kg] times the particle's `mass` toward `target`, critically damped so it
    /// pulls without ringing, the same for light and heavy particles.
    pub fn grab(particle: u32, target: Vec3, strength: f32, mass: f32) -> Self {
        let k = strength * mass;
        ExternalForce::pull(particle, target, k, 2.0 * (k * mass).sqrt())
    }
}

/// The grab tool's default strength [N/m per kg] ([`ExternalForce::grab`]).
pub const DEFAULT_GRAB_STRENGTH: f32 = 2000.0;

/// The stages of one integration, in the order both engines run them (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stage {
    /// Springs, gravity, drag and wind, external forces.
    Forces,
    /// The time integration scheme; pins.
    Integrate,
    /// Position-level constraints and contacts ([`Slot::Constraints`]).
    Constraints,
    /// Walls, then tools ([`Slot::Collisions`]).
    Collisions,
}

impl Stage {
    pub const ORDER: [Stage; 4] = [
        Stage::Forces,
        Stage::Integrate,
        Stage::Constraints,
        Stage::Collisions,
    ];

    /// The stage's name in docs, GPU debug labels and profiles.
    pub fn name(self) -> &'static str {
        match self {
            Stage::Forces => "forces",
            Stage::Integrate => "integrate",
            Stage::Constraints => "constraints",
            Stage::Collisions => "collisions",
        }
    }
}

/// Where a [`PositionStage`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Slot {
    /// After integration, before the walls: constraints and contacts.
    Constraints,
    /// After the walls: tools (a blade obstacle, a probe).
    Collisions,
}

/// The integration's result as a position stage sees it: the positions and velocities
/// at its start (`prev`) and the new ones, which the stage corrects in place.
pub struct Kinematics<'a> {
    pub prev_pos: &'a Vec3s,
    pub prev_vel: &'a Vec3s,
    pub pos: &'a mut Vec3s,
    pub vel: &'a mut Vec3s,
}

/// A stage that corrects positions (and velocities) after integration: a constraint,
/// contacts, a tool. It runs once per integration, on every CPU thread it likes (it is
/// called inside the engine's pool), and must give the same result for any number of
/// threads.
pub trait PositionStage: Send + Sync {
    /// For profiles and errors.
    fn name(&self) -> &str;
    fn apply(&self, lattice: &Lattice, params: &Params, state: &State, k: Kinematics<'_>);
}

/// Scratch memory of the CPU stepper (the back buffer) and the position stages in its
/// slots. Holds no simulation data between steps.
#[derive(Default)]
pub struct Stepper {
    next_pos: Vec3s,
    next_vel: Vec3s,
    stats: Vec<RowStats>,
    constraints: Vec<Box<dyn PositionStage>>,
    collisions: Vec<Box<dyn PositionStage>>,
    /// Scratch of the particle contacts ([`crate::contact`]).
    contacts: ContactSolver,
    /// Scratch of the VBD sweeps (`step/vbd.rs`).
    vbd: vbd::Scratch,
    /// Stop at the bounds of [`Instability`] (always, except in [`Stepper::unchecked`]).
    unchecked: bool,
}

impl std::fmt::Debug for Stepper {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let names = |v: &[Box<dyn PositionStage>]| {
            v.iter().map(|s| s.name().to_owned()).collect::<Vec<_>>()
        };
        f.debug_struct("Stepper")
            .field("particles", &self.next_pos.len())
            .field("constraints", &names(&self.constraints))
            .field("collisions", &names(&self.collisions))
            .finish()
    }
}

/// What all rows report together after an integration.
#[derive(Clone, Copy, Debug)]
struct Extremes {
    finite: bool,
    largest_move: f32,
    fastest: f32,
    longest: f32,
}

impl Default for Extremes {
    fn default() -> Self {
        Extremes {
            finite: true,
            largest_move: 0.0,
            fastest: 0.0,
            longest: 0.0,
        }
    }
}

/// What one row reports after an integration.
#[derive(Clone, Copy, Debug)]
struct RowStats {
    bounds: RowBounds,
    springs: SpringExtremes,
    largest_move: f32,
    finite: bool,
}

/// The extremes of the alive springs of a slab, measured in stage 1.
#[derive(Clone, Copy, Debug, Default)]
struct SpringExtremes {
    /// The longest spring [m].
    longest: f32,
    /// The fastest rate at which a spring's two ends approach or separate [m/s].
    fastest: f32,
}

impl RowStats {
    /// Before the walls of the unfused order: only the springs are measured.
    fn springs_only(springs: SpringExtremes) -> Self {
        RowStats {
            bounds: RowBounds {
                min: Vec3::ZERO,
                max: Vec3::ZERO,
            },
            springs,
            largest_move: 0.0,
            finite: true,
        }
    }
}

/// The two ends of a structural spring may approach or separate by at most this many
/// spacings in one integration.
///
/// Each integration couples a particle only to its neighbours, so two neighbours that
/// close in on each other (or fly apart) by a large part of a spacing in one integration
/// have outrun the spring between them: they can pass through each other before it acts,
/// and the explicit scheme no longer follows the physics. The bound is on relative
/// motion, so a body may move as fast as it likes as a whole. Half a spacing is far above
/// what stable runs reach (a soft box dropped from 1 m onto the floor: the bottom stops
/// while the layer above still moves at 4.4 m/s, 9·10⁻⁴ m per integration of 2·10⁻⁴ s,
/// against p/2 = 0.0125 m at p = 0.025 m) and far below what the measured blow-ups reach
/// within a few steps.
pub const MAX_MOVE_PER_INTEGRATION: f32 = 0.5;
/// No particle may travel more than this many spacings in one integration, measured on
/// the state the integration produces. Whatever the body does as a whole, 2p per
/// integration is beyond anything in a room (at p = 0.025 m and h = 2·10⁻⁴ s, 250 m/s),
/// while a blow-up passes it in its first runaway integration; so the state kept when it
/// trips is the one before the runaway (the closing-rate bound is measured on the state an
/// integration starts from, one integration later).
pub const MAX_TRAVEL_PER_INTEGRATION: f32 = 2.0;

/// No alive spring may grow longer than this many times the longest rest length (2p, a
/// bend spring). A Hookean lattice describes a material up to strains of order one (the
/// very soft preset slumps by 50 % under its own weight, a hard pull of the grab tool
/// stretches a spring about twofold); a blow-up grows exponentially and passes ten times
/// within a few integrations, so ten leaves a wide margin on both sides.
pub const MAX_STRETCH: f32 = 10.0;

/// The bounds of [`Instability`] on a lattice of spacing `spacing`: the largest change of a
/// spring's length in one integration and the longest alive spring \[m\].
pub fn instability_bounds(spacing: f32) -> (f32, f32) {
    (
        MAX_MOVE_PER_INTEGRATION * spacing,
        MAX_STRETCH * 2.0 * spacing,
    )
}

/// The farthest a particle may travel in one integration \[m\] ([`MAX_TRAVEL_PER_INTEGRATION`]).
pub fn travel_bound(spacing: f32) -> f32 {
    MAX_TRAVEL_PER_INTEGRATION * spacing
}

/// What made the state unphysical.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Instability {
    /// A position or velocity became NaN or infinite (beyond f32's range).
    NonFinite,
    /// The ends of a spring approached or separated by `moved` \[m\] in one integration,
    /// more than `bound` ([`MAX_MOVE_PER_INTEGRATION`] spacings).
    TooFast { moved: Option<f32>, bound: f32 },
    /// An alive spring grew to `length` \[m\], more than `bound` ([`MAX_STRETCH`] × 2p).
    Overstretched { length: Option<f32>, bound: f32 },
    /// A particle travelled `moved` \[m\] in one integration, more than `bound`
    /// ([`MAX_TRAVEL_PER_INTEGRATION`] spacings).
    Runaway { moved: Option<f32>, bound: f32 },
}

impl std::fmt::Display for Instability {
    /// A size the engine measured (the GPU knows only which bound was passed).
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let by = |v: Option<f32>| v.map_or(String::new(), |v| format!("{v:.3e} m, "));
        match *self {
            Instability::NonFinite => write!(f, "a position or velocity became non-finite"),
            Instability::TooFast { moved, bound } => write!(
                f,
                "two neighbouring particles closed in or flew apart by {}more than half a spacing ({bound:.3e} m), in one integration",
                by(moved)
            ),
            Instability::Overstretched { length, bound } => write!(
                f,
                "a spring stretched {}longer than {MAX_STRETCH} times the longest rest length, 2p ({bound:.3e} m)",
                by(length)
            ),
            Instability::Runaway { moved, bound } => write!(
                f,
                "a particle travelled {}more than two spacings ({bound:.3e} m), in one integration",
                by(moved)
            ),
        }
    }
}

/// The step became unphysical ([`Instability`]); the state is left as it was before the
/// failing integration (the GPU engine: as it was at its last check).
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub struct BlowUp {
    /// When it was found (the CPU: the failing integration's start).
    pub time: f64,
    pub step: u64,
    pub what: Instability,
    /// The GPU finds it at a check: the last check that found the state physical, as
    /// (time, step); the state is rolled back there.
    pub since: Option<(f64, u64)>,
    /// Whether the integration step lies inside the stability estimate (then dt is not
    /// the first suspect).
    pub inside_estimate: bool,
    /// Whether the large-step solver ([`Integrator::Vbd`]) ran: no bound on dt, but its
    /// sweeps may not have converged.
    pub implicit: bool,
}

impl std::fmt::Display for BlowUp {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.since {
            Some((t0, s0)) => write!(
                f,
                "the simulation blew up between t = {t0:.6} s (step {s0}) and t = {:.6} s (step {})",
                self.time, self.step
            )?,
            None => write!(
                f,
                "the simulation blew up at t = {:.6} s (step {})",
                self.time, self.step
            )?,
        }
        if self.implicit {
            write!(
                f,
                ": {}; the large-step solver has no bound on dt, so look for an extreme value (a force or pull, gravity, wind, a mass or a material far from the rest), then raise solver.iterations or lower dt",
                self.what
            )
        } else if self.inside_estimate {
            write!(
                f,
                ": {}; the step is inside the stability estimate, so look for an extreme value (a force or pull, gravity, wind, a mass or a material far from the rest), then lower dt",
                self.what
            )
        } else {
            write!(
                f,
                ": {}; lower dt (`sectio info` prints the stable estimate), raise solver.substeps or soften the material",
                self.what
            )
        }
    }
}

/// Per-bit constants of the spring model for one body.
struct SpringTable {
    stiffness: [f32; BITS],
    damping: [f32; BITS],
    rest: [f32; BITS],
    index_offset: [isize; BITS],
}

impl SpringTable {
    fn new(lattice: &Lattice, body: usize, params: &Params) -> Self {
        let material = lattice.body_params(body, params).material;
        let spacing = lattice.bodies()[body].spacing;
        let mut t = SpringTable {
            stiffness: [0.0; BITS],
            damping: [0.0; BITS],
            rest: [0.0; BITS],
            index_offset: [0; BITS],
        };
        for b in 0..BITS {
            let sp = material.of_kind(kind_of_bit(b));
            t.stiffness[b] = sp.stiffness;
            t.damping[b] = sp.damping;
            t.rest[b] = rest_factor(b) * spacing;
            t.index_offset[b] = lattice.index_offset(b);
        }
        t
    }
}

/// The spring tables of every body (a spring starts and ends in one body, so the slab it
/// starts in picks its table: [`Lattice::body_of_slab`]).
struct SpringTables {
    of_body: Vec<SpringTable>,
}

impl SpringTables {
    fn new(lattice: &Lattice, params: &Params) -> Self {
        SpringTables {
            of_body: (0..lattice.bodies().len())
                .map(|k| SpringTable::new(lattice, k, params))
                .collect(),
        }
    }

    fn of_slab(&self, lattice: &Lattice, s: usize) -> &SpringTable {
        &self.of_body[lattice.body_of_slab(s)]
    }
}

/// Constants of the integration stage.
#[derive(Clone, Copy)]
struct Motion {
    integrator: Integrator,
    /// Sweeps per integration of [`Integrator::Vbd`].
    iterations: u32,
    h: f32,
    gravity: Vec3,
    wind: Vec3,
    drag: f32,
    /// [`Lattice::max_drag_rate`].
    max_drag_rate: f32,
    room: Room,
    restitution: f32,
    /// Wall hits slower than this bounce with no restitution ([`resting_speed`]).
    resting_speed: f32,
    friction: f32,
}

/// The normal speed below which a wall hit is a resting contact, not an impact: what
/// gravity adds in two integrations of length `h`. A body resting on the floor then lies
/// still instead of hopping by g·h every integration (as Box2D's restitution threshold).
pub fn resting_speed(gravity: Vec3, h: f32) -> f32 {
    2.0 * gravity.length() * h
}

impl Motion {
    /// Whether a hit on a wall of axis bounds `lo`..`hi` by a particle that arrives with
    /// normal velocity `v` and started the integration at `start` is an impact (it started
    /// off the wall and hits faster than [`resting_speed`]: it bounces with the scene's
    /// restitution) rather than a resting contact (no bounce). The one rule of both
    /// solvers' walls (`collide_walls`, `vbd.rs`'s `walls`; step.wgsl's `is_impact` is its
    /// WGSL twin, for both of its walls).
    #[inline(always)]
    fn is_impact(&self, v: f32, start: f32, lo: f32, hi: f32) -> bool {
        let was_off = (start > lo) & (start < hi);
        (v.abs() > self.resting_speed) & was_off
    }

    /// The restitution of that hit: the scene's for an impact, none for a resting contact.
    #[inline(always)]
    fn restitution_of_hit(&self, v: f32, start: f32, lo: f32, hi: f32) -> f32 {
        if self.is_impact(v, start, lo, hi) {
            self.restitution
        } else {
            0.0
        }
    }

    fn new(params: &Params, lattice: &Lattice) -> Self {
        Motion {
            max_drag_rate: lattice.max_drag_rate(params),
            integrator: params.solver.integrator,
            iterations: params.solver.iterations,
            h: params.solver.h(),
            gravity: params.world.gravity,
            wind: params.world.wind,
            drag: params.world.drag,
            room: params.world.room,
            restitution: params.world.restitution,
            resting_speed: resting_speed(params.world.gravity, params.solver.h()),
            friction: params.world.friction,
        }
    }
}

/// A particle pushed by an external force (held particles are found by their flags).
#[derive(Clone, Copy, Debug)]
struct Special {
    particle: usize,
    force: ExternalForce,
}

impl Stepper {
    pub fn new() -> Self {
        Stepper::default()
    }

    /// Forget what is kept between steps about the particles' places (the contacts'
    /// partner lists): call after replacing the state.
    pub fn state_replaced(&mut self) {
        self.contacts.forget();
    }

    /// A stepper that stops only at non-finite values, not at the bounds of
    /// [`Instability`]: for tests of the scheme and the stages themselves, which drive
    /// states on purpose that no scene should reach (particles thrown at walls at 50 m/s,
    /// an undamped scheme gaining energy). Simulations never use it.
    pub fn unchecked() -> Self {
        Stepper {
            unchecked: true,
            ..Stepper::default()
        }
    }

    /// Run `stage` in `slot` at every integration from now on (after those already there).
    pub fn add_stage(&mut self, slot: Slot, stage: Box<dyn PositionStage>) {
        match slot {
            Slot::Constraints => self.constraints.push(stage),
            Slot::Collisions => self.collisions.push(stage),
        }
    }

    /// The extremes of the integration just done, over all rows.
    fn extremes(&self) -> Extremes {
        self.stats
            .iter()
            .fold(Extremes::default(), |e, r| Extremes {
                finite: e.finite && r.finite,
                largest_move: e.largest_move.max(r.largest_move),
                fastest: e.fastest.max(r.springs.fastest),
                longest: e.longest.max(r.springs.longest),
            })
    }

    /// What, if anything, makes the integration just done unphysical.
    fn instability(
        &self,
        e: &Extremes,
        spacing: f32,
        h: f32,
        integrator: Integrator,
    ) -> Option<Instability> {
        if !e.finite {
            return Some(Instability::NonFinite);
        }
        if self.unchecked {
            return None;
        }
        // First what the new state shows, so that the state kept is the one before.
        let travel = if integrator.is_explicit() {
            travel_bound(spacing)
        } else {
            vbd_travel_bound(spacing, h)
        };
        if e.largest_move > travel {
            return Some(Instability::Runaway {
                moved: Some(e.largest_move),
                bound: travel,
            });
        }
        let (max_move, max_length) = instability_bounds(spacing);
        // The same comparison as the GPU kernel's: the rate against the bound over h.
        // (VBD measures no rates: an implicit step is not outrun by its springs.)
        if integrator.is_explicit() && e.fastest > max_move / h {
            return Some(Instability::TooFast {
                moved: Some(e.fastest * h),
                bound: max_move,
            });
        }
        if e.longest > max_length {
            return Some(Instability::Overstretched {
                length: Some(e.longest),
                bound: max_length,
            });
        }
        None
    }

    /// Whether the stages run fused in one pass per row (no position stage registered).
    pub fn is_fused(&self) -> bool {
        self.constraints.is_empty() && self.collisions.is_empty()
    }

    /// Advance `state` by one step of `params.solver.dt` (all its integrations).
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
        self.step_with(lattice, params, state, external, &[], None)
    }

    /// [`Stepper::step`] with blades holding the material back ([`crate::obstacle`]), as
    /// tools after the walls, and the particle contacts among `contacts`
    /// ([`crate::contact`]; None: no contacts) before them.
    pub fn step_with(
        &mut self,
        lattice: &Lattice,
        params: &Params,
        state: &mut State,
        external: &[ExternalForce],
        obstacles: &[Obstacle<'_>],
        contacts: Option<&Candidates>,
    ) -> Result<(), BlowUp> {
        let layout = Layout::dense(lattice);
        let contacts = contacts.map(Placed::in_lattice_order);
        self.step_in(
            &layout, lattice, params, state, external, obstacles, contacts,
        )
    }

    /// [`Stepper::step`] on a state stored in a packed [`Layout`] (`step/layout.rs`):
    /// `external` names particles by their packed index, `contacts` places its candidates
    /// there. Only the fused explicit step with no blades inside the body runs so
    /// ([`Stepper::can_step_packed`]).
    pub(crate) fn step_packed(
        &mut self,
        layout: &Layout,
        lattice: &Lattice,
        params: &Params,
        state: &mut State,
        external: &[ExternalForce],
        contacts: Option<Placed<'_>>,
    ) -> Result<(), BlowUp> {
        debug_assert!(
            self.can_step_packed(params),
            "only the fused explicit step packs"
        );
        self.step_in(layout, lattice, params, state, external, &[], contacts)
    }

    /// Whether a step with `params` (and no blades inside the body) can run on a packed
    /// state: the fused explicit step, whose stages look at rows (and the contacts at
    /// their candidates) only.
    pub(crate) fn can_step_packed(&self, params: &Params) -> bool {
        self.is_fused() && params.solver.integrator.is_explicit()
    }

    #[allow(clippy::too_many_arguments)]
    fn step_in(
        &mut self,
        layout: &Layout,
        lattice: &Lattice,
        params: &Params,
        state: &mut State,
        external: &[ExternalForce],
        obstacles: &[Obstacle<'_>],
        contacts: Option<Placed<'_>>,
    ) -> Result<(), BlowUp> {
        let n = layout.len();
        if self.next_pos.len() != n {
            self.next_pos = Vec3s::zeros(n);
            self.next_vel = Vec3s::zeros(n);
        }
        let table = SpringTables::new(lattice, params);
        let motion = Motion::new(params, lattice);
        let specials = specials(state, external);
        let mut last = Extremes::default();
        for _ in 0..params.solver.integrations {
            if contacts.is_none() {
                // Things may move any distance meanwhile: lists kept now would be stale.
                self.contacts.forget();
            }
            if self.is_fused() {
                self.integrate_once::<true>(layout, lattice, &table, &motion, state, &specials);
                last = self.extremes();
                if let Some(c) = contacts.filter(|_| last.finite) {
                    // The contacts move particles after the fused pass measured the moves
                    // (not after a pass that blew up: its NaN move would poison the
                    // contacts' drift; the step reports the blow-up below).
                    last.largest_move += self.push_apart(
                        layout,
                        lattice,
                        params,
                        c,
                        state,
                        motion.h,
                        last.largest_move,
                    );
                }
                // The blades only take particles back: the measures stay bounds.
                if !obstacles.is_empty() && last.finite {
                    debug_assert!(layout.dense, "blades hold back particles by lattice index");
                    self.hold_back(layout, obstacles, state, motion.h);
                }
            } else {
                self.integrate_in_stages(
                    lattice, params, &table, &motion, state, &specials, obstacles, contacts,
                );
                last = self.extremes();
            }
            let spacing = lattice.largest_spacing();
            if let Some(what) = self.instability(&last, spacing, motion.h, motion.integrator) {
                return Err(BlowUp {
                    time: state.time,
                    step: state.steps,
                    what,
                    since: None,
                    inside_estimate: params.inside_stability_estimate(lattice),
                    implicit: !motion.integrator.is_explicit(),
                });
            }
            std::mem::swap(&mut state.pos, &mut self.next_pos);
            std::mem::swap(&mut state.vel, &mut self.next_vel);
            state.time += f64::from(motion.h);
        }
        state.steps += 1;
        state.row_bounds.clear();
        state.row_bounds.extend(self.stats.iter().map(|s| s.bounds));
        // Springs were measured before the last move; each end moved at most `largest_move`.
        state.reach = reach_bound(last.longest, last.largest_move);
        Ok(())
    }

    /// The particle contacts after the fused pass ([`crate::contact`]), no particle having
    /// moved farther than `moved` in it: the rows of the particles they moved have their
    /// bounds grown to hold them. Returns the largest correction.
    #[allow(clippy::too_many_arguments)]
    fn push_apart(
        &mut self,
        layout: &Layout,
        lattice: &Lattice,
        params: &Params,
        candidates: Placed<'_>,
        state: &State,
        h: f32,
        moved: f32,
    ) -> f32 {
        let (pushed, largest) = self.contacts.solve(
            lattice,
            &params.contacts,
            candidates,
            state,
            &mut self.next_pos,
            &mut self.next_vel,
            h,
            params.world.room,
            moved,
        );
        self.grow_bounds(layout, pushed.into_iter().map(|i| i as usize));
        largest
    }

    /// Grow the bounds of the rows of particles `moved` (lattice indices) to hold their
    /// new positions.
    fn grow_bounds(&mut self, layout: &Layout, moved: impl IntoIterator<Item = usize>) {
        let nz = layout.dims[2];
        for i in moved {
            let Some(k) = layout.index_of(i) else {
                continue;
            };
            let b = &mut self.stats[i / nz].bounds;
            let p = self.next_pos.get(k);
            b.min = b.min.min(p);
            b.max = b.max.max(p);
        }
    }

    /// The blades as obstacles after the fused pass: only the particles they passed are
    /// looked at, and the rows of those corrected have their bounds grown to hold them
    /// (a correction never lengthens a particle's move, so the reach stays a bound).
    fn hold_back(&mut self, layout: &Layout, obstacles: &[Obstacle<'_>], state: &State, h: f32) {
        let corrected =
            apply_obstacles(obstacles, state, h, &mut self.next_pos, &mut self.next_vel);
        self.grow_bounds(layout, corrected);
    }

    /// The unfused order: stages 1-2 over every row, then the constraint stages, the walls,
    /// the collision stages, the blades as obstacles, and the row statistics.
    #[allow(clippy::too_many_arguments)]
    fn integrate_in_stages(
        &mut self,
        lattice: &Lattice,
        params: &Params,
        table: &SpringTables,
        motion: &Motion,
        state: &State,
        specials: &[Special],
        obstacles: &[Obstacle<'_>],
        contacts: Option<Placed<'_>>,
    ) {
        let layout = Layout::dense(lattice);
        self.integrate_once::<false>(&layout, lattice, table, motion, state, specials);
        let springs: Vec<SpringExtremes> = self.stats.iter().map(|s| s.springs).collect();
        let run = |stages: &[Box<dyn PositionStage>], np: &mut Vec3s, nv: &mut Vec3s| {
            for stage in stages {
                let k = Kinematics {
                    prev_pos: &state.pos,
                    prev_vel: &state.vel,
                    pos: np,
                    vel: nv,
                };
                stage.apply(lattice, params, state, k);
            }
        };
        run(&self.constraints, &mut self.next_pos, &mut self.next_vel);
        let [_, ny, nz] = lattice.dims;
        let pos = &state.pos;
        chunks_of(&mut self.next_pos, &mut self.next_vel, nz)
            .enumerate()
            .for_each_init(
                || SlabForces::impulse_scratch(nz),
                |impulse, (row, mut out)| {
                    let r = row * nz..(row + 1) * nz;
                    let old = [&pos.x[r.clone()], &pos.y[r.clone()], &pos.z[r]];
                    collide_walls(motion, &mut out, old, impulse)
                },
            );
        run(&self.collisions, &mut self.next_pos, &mut self.next_vel);
        if let Some(c) = contacts {
            // The moves so far: the walls and the stages only take particles back.
            let moved = travel_so_far(&state.pos, &self.next_pos);
            self.contacts.solve(
                lattice,
                &params.contacts,
                c,
                state,
                &mut self.next_pos,
                &mut self.next_vel,
                motion.h,
                params.world.room,
                moved,
            );
        }
        apply_obstacles(
            obstacles,
            state,
            motion.h,
            &mut self.next_pos,
            &mut self.next_vel,
        );
        let pos = &state.pos;
        let stats: Vec<RowStats> = chunks_of(&mut self.next_pos, &mut self.next_vel, nz)
            .enumerate()
            .map(|(row, out)| {
                // Over the row's places, as the fused pass measures them.
                let places = row_places(lattice, row / ny, row % ny);
                let r = row * nz + places.start..row * nz + places.end;
                let old = [&pos.x[r.clone()], &pos.y[r.clone()], &pos.z[r]];
                row_stats(&out.within(places), old, springs[row])
            })
            .collect();
        self.stats = stats;
    }

    /// Stages 1, 2 and, when `FUSED`, the walls, over every slab in parallel. A constant
    /// parameter, so that the fused fast path compiles to exactly the loop it was.
    fn integrate_once<const FUSED: bool>(
        &mut self,
        layout: &Layout,
        lattice: &Lattice,
        table: &SpringTables,
        motion: &Motion,
        state: &State,
        specials: &[Special],
    ) {
        if motion.integrator == Integrator::Vbd {
            self.stats = vbd::integrate::<FUSED>(
                lattice,
                table,
                motion,
                state,
                specials,
                motion.iterations,
                &mut self.vbd,
                &mut self.next_pos,
                &mut self.next_vel,
            );
            return;
        }
        let nx = lattice.dims[0];
        // Chunks of whole slabs; each recomputes the springs of the two slabs before it that
        // reach into it.
        // Two chunks per thread balance the load while keeping that overhead small. The
        // chunking does not change the result (see the module docs).
        let chunks = (2 * rayon::current_num_threads()).clamp(1, nx.max(1));
        let chunk_slabs = nx.div_ceil(chunks).max(1);
        let firsts: Vec<usize> = (0..nx).step_by(chunk_slabs).collect();
        let mut outs = Vec::with_capacity(firsts.len());
        let mut rest = RowOut::of(&mut self.next_pos, &mut self.next_vel);
        for &first in &firsts {
            let last = (first + chunk_slabs).min(nx);
            let (chunk, tail) = rest.split_at(layout.slab_start[last] - layout.slab_start[first]);
            outs.push((first..last, chunk));
            rest = tail;
        }
        let stats: Vec<Vec<RowStats>> = outs
            .into_par_iter()
            .map(|(slabs, out)| {
                integrate_slabs::<FUSED>(
                    layout, lattice, slabs, table, motion, state, out, specials,
                )
            })
            .collect();
        self.stats.clear();
        self.stats.extend(stats.into_iter().flatten());
    }
}

/// The farthest any particle lies from where it was (the unfused order's contacts have no
/// row statistics yet).
fn travel_so_far(from: &Vec3s, to: &Vec3s) -> f32 {
    (0..from.len())
        .into_par_iter()
        .map(|i| from.get(i).distance(to.get(i)))
        .reduce(|| 0.0, f32::max)
}

/// The external forces, sorted by particle.
fn specials(state: &State, external: &[ExternalForce]) -> Vec<Special> {
    // Held particles (pinned or absent: a shape's grid is half absent) are put back by
    // their row's flags (`finish_row`), not listed: a list entry costs a search per row.
    let mut list: Vec<Special> = Vec::new();
    for e in external {
        let i = e.particle as usize;
        if i < state.len() {
            list.push(Special {
                particle: i,
                force: *e,
            });
        }
    }
    list.sort_by_key(|s| s.particle);
    list
}

/// Particle `k` of a row's back buffer held at `at`, at rest (pinned or absent).
fn hold(out: &mut RowOut<'_>, k: usize, at: Vec3) {
    out.x[k] = at.x;
    out.y[k] = at.y;
    out.z[k] = at.z;
    out.vx[k] = 0.0;
    out.vy[k] = 0.0;
    out.vz[k] = 0.0;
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

impl<'a> RowOut<'a> {
    /// The whole back buffer.
    fn of(pos: &'a mut Vec3s, vel: &'a mut Vec3s) -> Self {
        RowOut {
            x: &mut pos.x,
            y: &mut pos.y,
            z: &mut pos.z,
            vx: &mut vel.x,
            vy: &mut vel.y,
            vz: &mut vel.z,
        }
    }

    /// The first `k` places, and the rest.
    fn split_at(self, k: usize) -> (RowOut<'a>, RowOut<'a>) {
        let (x, x1) = self.x.split_at_mut(k);
        let (y, y1) = self.y.split_at_mut(k);
        let (z, z1) = self.z.split_at_mut(k);
        let (vx, vx1) = self.vx.split_at_mut(k);
        let (vy, vy1) = self.vy.split_at_mut(k);
        let (vz, vz1) = self.vz.split_at_mut(k);
        (
            RowOut {
                x,
                y,
                z,
                vx,
                vy,
                vz,
            },
            RowOut {
                x: x1,
                y: y1,
                z: z1,
                vx: vx1,
                vy: vy1,
                vz: vz1,
            },
        )
    }

    /// The places `r` of the row.
    fn within(self, r: std::ops::Range<usize>) -> RowOut<'a> {
        RowOut {
            x: &mut self.x[r.clone()],
            y: &mut self.y[r.clone()],
            z: &mut self.z[r.clone()],
            vx: &mut self.vx[r.clone()],
            vy: &mut self.vy[r.clone()],
            vz: &mut self.vz[r],
        }
    }
}

/// Spring forces on three consecutive slabs (ix = s, s + 1, s + 2, in slots s mod 3, …):
/// while the springs of slab s are evaluated, slab s's forces get their last terms and
/// slabs s + 1 and s + 2 their first. A slot holds its slab's forces in the order of the
/// state's [`Layout`], from the slab's first array index.
struct SlabForces {
    slab: usize,
    f: [Vec<f32>; 3],
    /// The other ends' forces of the springs within the current slab (the y and z bits),
    /// summed over its bits and added to its forces once its springs are done: a buffer
    /// of their own, as both ends of such a spring can lie in the same stretch.
    in_slab: [Vec<f32>; 3],
    /// One bit's runs within the current tile.
    runs: Vec<Run>,
    /// Longest alive spring starting in the current slab.
    slab_springs: SpringExtremes,
    /// Normal impulses of the wall stage, per axis, for one row.
    impulse: [Vec<f32>; 3],
}

impl SlabForces {
    fn new(ny: usize, nz: usize) -> Self {
        let slab = ny * nz;
        SlabForces {
            slab,
            f: std::array::from_fn(|_| vec![0.0; 3 * slab]),
            in_slab: std::array::from_fn(|_| vec![0.0; slab]),
            runs: Vec::new(),
            slab_springs: SpringExtremes::default(),
            impulse: Self::impulse_scratch(nz),
        }
    }

    /// Scratch for the walls' normal impulses of one row.
    fn impulse_scratch(nz: usize) -> [Vec<f32>; 3] {
        std::array::from_fn(|_| vec![0.0; nz])
    }

    /// Range of slab `s`'s slot holding `count` forces from `offset` within the slab.
    fn at(&self, s: usize, offset: usize, count: usize) -> std::ops::Range<usize> {
        let start = (s % 3) * self.slab + offset;
        start..start + count
    }
}

/// The spring loop's SIMD width in particles: a shaped row's places are widened to it.
const LANES: usize = 8;

/// The springs with an even bit: each spring once, every one pointing to a later row.
const EVEN_BITS: [usize; 12] = [0, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20, 22];

/// Stages 1, 2 and (`FUSED`) the walls for the slabs `slabs` (ix range), writing the back
/// buffer `out` which covers exactly those slabs. Returns the stats of their rows, in
/// order (unfused: only the longest spring is known yet).
#[allow(clippy::too_many_arguments)]
fn integrate_slabs<const FUSED: bool>(
    layout: &Layout,
    lattice: &Lattice,
    slabs: std::ops::Range<usize>,
    table: &SpringTables,
    motion: &Motion,
    state: &State,
    mut out: RowOut<'_>,
    specials: &[Special],
) -> Vec<RowStats> {
    let [_, ny, nz] = lattice.dims;
    let mut w = SlabForces::new(ny, nz);
    let mut stats = Vec::with_capacity(slabs.len() * ny);
    for s in slabs.start.saturating_sub(2)..slabs.end {
        // The two slabs before the chunk, only for their springs that reach into it.
        let reach = slabs.start.saturating_sub(s);
        let table = table.of_slab(lattice, s);
        accumulate_springs(layout, lattice, s, reach, table, state, &mut w);
        if s >= slabs.start {
            for row in layout.slab_rows(s) {
                // The rows' slots follow each other through the chunk's back buffer.
                let (row_out, rest) = out.split_at(row.slot.len());
                out = rest;
                let lo = specials.partition_point(|p| p.particle < row.slot.start);
                let hi = specials.partition_point(|p| p.particle < row.slot.end);
                stats.push(finish_row::<FUSED>(
                    row,
                    layout.slab_start[s],
                    motion,
                    state,
                    row_out,
                    &mut w,
                    &specials[lo..hi],
                    s,
                ));
            }
        }
        // Slab s is finished; its slot is reused for slab s + 3. Only its places were
        // written (a packed slab is shorter than the grid's).
        let slot = w.at(s, 0, layout.slab(s).len());
        for f in &mut w.f {
            f[slot.clone()].fill(0.0);
        }
    }
    stats
}

/// Stage 1 for one slab: every spring with an even bit that starts in slab `s` and ends
/// `reach` slabs or more after it, added to both of its ends. The others add nothing to
/// the slabs from `s + reach` on, so their terms arrive there in the same order.
fn accumulate_springs(
    layout: &Layout,
    lattice: &Lattice,
    s: usize,
    reach: usize,
    table: &SpringTable,
    state: &State,
    w: &mut SlabForces,
) {
    let [nx, ny, _] = lattice.dims;
    // Bits of the longest length and the fastest closing: non-negative floats order like
    // their bits.
    let (mut longest, mut fastest) = (0u32, 0u32);
    let mut add = |w: &mut SlabForces, b: usize, runs: &[Run]| {
        if !runs.is_empty() {
            let (l, v) = spring_range(layout, state, table, w, s, b, runs);
            longest = longest.max(l);
            fastest = fastest.max(v);
        }
    };
    // Tile by tile: all bits over a few rows before the next rows, so that their
    // particles are still in cache for the next bit (a box's slab is one tile).
    if let Some(cached) = &layout.runs {
        // A packed layout made its runs once.
        for bits in cached.tiles_of(s) {
            for (e, &b) in EVEN_BITS.iter().enumerate() {
                if OFFSETS[b][0] as usize >= reach {
                    add(w, b, cached.runs(&bits[e]));
                }
            }
        }
    } else {
        let mut runs = std::mem::take(&mut w.runs);
        let mut first = 0;
        while first < ny {
            let tile = tile_of(layout, s, first);
            for b in EVEN_BITS {
                let ox = OFFSETS[b][0] as usize;
                if ox >= reach && s + ox < nx {
                    runs_of_bit(layout, b, s, tile.clone(), &mut runs);
                    add(w, b, &runs);
                }
            }
            first = tile.end;
        }
        w.runs = runs;
    }
    w.slab_springs = SpringExtremes {
        longest: f32::from_bits(longest),
        fastest: f32::from_bits(fastest),
    };
    if reach > 0 {
        // No in-slab spring ran, and the slab's own forces are not wanted.
        return;
    }
    // The in-slab springs' other ends, all bits at once.
    let own = w.at(s, 0, layout.slab(s).len());
    for (f, g) in w.f.iter_mut().zip(&mut w.in_slab) {
        add_and_clear(&mut f[own.clone()], &mut g[..own.len()]);
    }
}

/// The springs of even bit `b` that start in slab `s`, over `runs` ([`runs_of_bit`]):
/// their forces into `w`; returns the bits of the longest length and the fastest closing
/// among them.
fn spring_range(
    layout: &Layout,
    state: &State,
    table: &SpringTable,
    w: &mut SlabForces,
    s: usize,
    b: usize,
    runs: &[Run],
) -> (u32, u32) {
    let ox = OFFSETS[b][0] as usize;
    let (pos, vel) = (&state.pos, &state.vel);
    let (i, j) = (layout.slab(s), layout.slab(s + ox));
    let run = SpringRun {
        xi: [&pos.x[i.clone()], &pos.y[i.clone()], &pos.z[i.clone()]],
        vi: [&vel.x[i.clone()], &vel.y[i.clone()], &vel.z[i.clone()]],
        xj: [&pos.x[j.clone()], &pos.y[j.clone()], &pos.z[j.clone()]],
        vj: [&vel.x[j.clone()], &vel.y[j.clone()], &vel.z[j.clone()]],
        alive: &state.alive[i.clone()],
        share: &state.shares.of_bit(b)[i.clone()],
    };
    let own = w.at(s, 0, i.len());
    let other = w.at(s + ox, 0, j.len());
    let constants = (table.stiffness[b], table.damping[b], table.rest[b]);
    // The closing rate is watched on the structural springs, the nearest
    // neighbours (an unstable mode shows there first); the others skip that work.
    let rate = kind_of_bit(b) == SpringKind::Structural;
    let [fx, fy, fz] = &mut w.f;
    let [own, other] = if ox > 0 {
        // The other ends lie in another slab's slot.
        let [(own_x, other_x), (own_y, other_y), (own_z, other_z)] =
            [fx, fy, fz].map(|f| two_mut(f, own.clone(), other.clone()));
        [[own_x, own_y, own_z], [other_x, other_y, other_z]]
    } else {
        let [gx, gy, gz] = &mut w.in_slab;
        [
            [fx, fy, fz].map(|f| &mut f[own.clone()]),
            [gx, gy, gz].map(|g| &mut g[..j.len()]),
        ]
    };
    match rate {
        true => spring_run::<true>(&run, runs, b as u32, constants, own, other),
        false => spring_run::<false>(&run, runs, b as u32, constants, own, other),
    }
}

/// Two disjoint ranges of one slice, mutably.
fn two_mut(
    v: &mut [f32],
    a: std::ops::Range<usize>,
    b: std::ops::Range<usize>,
) -> (&mut [f32], &mut [f32]) {
    debug_assert!(
        a.end <= b.start || b.end <= a.start,
        "{a:?} and {b:?} overlap"
    );
    if a.start < b.start {
        let (lo, hi) = v.split_at_mut(b.start);
        (&mut lo[a], &mut hi[..b.len()])
    } else {
        let (lo, hi) = v.split_at_mut(a.start);
        (&mut hi[..a.len()], &mut lo[b])
    }
}

/// `from` added to `into`, and cleared.
fn add_and_clear(into: &mut [f32], from: &mut [f32]) {
    for (a, b) in into.iter_mut().zip(from) {
        *a += *b;
        *b = 0.0;
    }
}

/// The rest of stage 1 (external forces), stage 2 and (`FUSED`) the walls for one row
/// whose spring forces are complete (its slab `s` starting at array index `slab_start`),
/// over its places; the absent particles beyond them are held where they are.
#[allow(clippy::too_many_arguments)]
fn finish_row<const FUSED: bool>(
    row: &RowSlot,
    slab_start: usize,
    motion: &Motion,
    state: &State,
    mut out: RowOut<'_>,
    w: &mut SlabForces,
    specials: &[Special],
    s: usize,
) -> RowStats {
    let base = row.slot.start;
    let forces = w.at(s, base - slab_start, row.slot.len());
    // The row's places, counted from its slot's start.
    let places = row.places().start - base..row.places().end - base;
    for p in specials {
        let k = p.particle - base;
        if !places.contains(&k) {
            // Absent: held where it is, whatever pushes it.
            continue;
        }
        let e = &p.force;
        let (x, v) = (state.pos.get(p.particle), state.vel.get(p.particle));
        let f = e.at(x, v);
        w.f[0][forces.start + k] += f.x;
        w.f[1][forces.start + k] += f.y;
        w.f[2][forces.start + k] += f.z;
    }
    let (pos, vel) = (&state.pos, &state.vel);
    hold_beyond(
        &mut out,
        [&pos.x, &pos.y, &pos.z].map(|a| &a[row.slot.clone()]),
        &places,
    );
    let mut out = out.within(places.clone());
    let r = row.places();
    let forces = forces.start + places.start..forces.start + places.end;
    let inv_mass = &state.inv_mass()[r.clone()];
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
        integrate_axis(
            motion,
            axis,
            &x[r.clone()],
            &v[r.clone()],
            f,
            inv_mass,
            x1,
            v1,
        );
    }
    // Held particles (pinned, absent) stay where they are, at rest.
    let row_flags = &state.flags[r.clone()];
    if row_flags.iter().any(|&f| f & flags::HELD != 0) {
        for (k, &f) in row_flags.iter().enumerate() {
            if f & flags::HELD != 0 {
                hold(&mut out, k, pos.get(r.start + k));
            }
        }
    }
    if !FUSED {
        return RowStats::springs_only(w.slab_springs);
    }
    let old = [&pos.x[r.clone()], &pos.y[r.clone()], &pos.z[r.clone()]];
    collide_walls(motion, &mut out, old, &mut w.impulse);
    row_stats(
        &out,
        [&pos.x[r.clone()], &pos.y[r.clone()], &pos.z[r]],
        w.slab_springs,
    )
}

/// The absent particles of a row beyond its `places`, held where they are (`at`), at
/// rest, in the row's back buffer.
fn hold_beyond(out: &mut RowOut<'_>, at: [&[f32]; 3], places: &std::ops::Range<usize>) {
    let n = out.x.len();
    for range in [0..places.start, places.end..n] {
        if range.is_empty() {
            continue;
        }
        for (x1, x) in [&mut *out.x, &mut *out.y, &mut *out.z].into_iter().zip(at) {
            x1[range.clone()].copy_from_slice(&x[range.clone()]);
        }
        for v1 in [&mut *out.vx, &mut *out.vy, &mut *out.vz] {
            v1[range.clone()].fill(0.0);
        }
    }
}

/// The back buffer in runs of `len` particles (rows, or chunks of slabs), in order, as
/// parallel [`RowOut`]s.
fn chunks_of<'a>(
    pos: &'a mut Vec3s,
    vel: &'a mut Vec3s,
    len: usize,
) -> impl IndexedParallelIterator<Item = RowOut<'a>> {
    (
        pos.x.par_chunks_mut(len),
        pos.y.par_chunks_mut(len),
        pos.z.par_chunks_mut(len),
        vel.x.par_chunks_mut(len),
        vel.y.par_chunks_mut(len),
        vel.z.par_chunks_mut(len),
    )
        .into_par_iter()
        .map(|(x, y, z, vx, vy, vz)| RowOut {
            x,
            y,
            z,
            vx,
            vy,
            vz,
        })
}

/// Two runs of particles of equal length: `i` and its neighbours `j` through one bit.
struct SpringRun<'a> {
    xi: [&'a [f32]; 3],
    vi: [&'a [f32]; 3],
    xj: [&'a [f32]; 3],
    vj: [&'a [f32]; 3],
    alive: &'a [u32],
    /// The springs' shares of their cells ([`crate::state::SpringShares`]).
    share: &'a [u8],
}

/// The innermost loop: the force on `i` of each spring of one direction over `runs` (the
/// material's constants times the spring's share of its cells), added to its own end
/// (`fx`, `fy`, `fz`) and subtracted from the other (`rx`, `ry`, `rz`: another slab's
/// slot, or the in-slab springs' buffer, never the slice of the own ends); returns the
/// bits of the longest alive spring and (`RATE`) of the fastest rate at which one's ends
/// close in or separate (non-negative floats order like their bits, and an integer maximum
/// vectorizes). Written branch-free over equal length slices so that it vectorizes.
#[inline(always)]
fn spring_run<const RATE: bool>(
    r: &SpringRun<'_>,
    runs: &[Run],
    bit: u32,
    (k, c, rest): (f32, f32, f32),
    [fx, fy, fz]: [&mut [f32]; 3],
    [rx, ry, rz]: [&mut [f32]; 3],
) -> (u32, u32) {
    spring_lanes::<RATE>(r, runs, bit, (k, c, rest), fx, fy, fz, rx, ry, rz)
}

/// [`spring_run`] with each slice it writes an argument of its own, so that the compiler
/// knows they overlap nothing else (no run-time overlap checks at every run).
#[allow(clippy::too_many_arguments)]
#[inline(never)]
fn spring_lanes<const RATE: bool>(
    r: &SpringRun<'_>,
    runs: &[Run],
    bit: u32,
    (k, c, rest): (f32, f32, f32),
    fx: &mut [f32],
    fy: &mut [f32],
    fz: &mut [f32],
    rx: &mut [f32],
    ry: &mut [f32],
    rz: &mut [f32],
) -> (u32, u32) {
    let (mut longest, mut fastest) = (0u32, 0u32);
    for run in runs {
        let (n, i, j) = (run.len, run.i..run.i + run.len, run.j..run.j + run.len);
        let [xi, yi, zi] = r.xi.map(|a| &a[i.clone()]);
        let [vxi, vyi, vzi] = r.vi.map(|a| &a[i.clone()]);
        let [xj, yj, zj] = r.xj.map(|a| &a[j.clone()]);
        let [vxj, vyj, vzj] = r.vj.map(|a| &a[j.clone()]);
        let (alive, share) = (&r.alive[i.clone()], &r.share[i.clone()]);
        let (fx, fy, fz) = (&mut fx[i.clone()], &mut fy[i.clone()], &mut fz[i.clone()]);
        let (rx, ry, rz) = (&mut rx[j.clone()], &mut ry[j.clone()], &mut rz[j]);
        for t in 0..n {
            let dx = xj[t] - xi[t];
            let dy = yj[t] - yi[t];
            let dz = zj[t] - zi[t];
            let len = (dx * dx + dy * dy + dz * dz).sqrt();
            let alive = (alive[t] >> bit) & 1 != 0;
            let inv = if alive && len > 0.0 { 1.0 / len } else { 0.0 };
            let weighted = inv * SpringShares::factor(share[t]);
            let closing = (vxj[t] - vxi[t]) * dx + (vyj[t] - vyi[t]) * dy + (vzj[t] - vzi[t]) * dz;
            // The rate the ends close in along the spring (0 for a broken one: inv is 0).
            let rate = closing * inv;
            let along = (k * (len - rest) + c * rate) * weighted;
            let (gx, gy, gz) = (along * dx, along * dy, along * dz);
            fx[t] += gx;
            fy[t] += gy;
            fz[t] += gz;
            rx[t] -= gx;
            ry[t] -= gy;
            rz[t] -= gz;
            longest = longest.max(if alive { len.to_bits() } else { 0 });
            if RATE {
                fastest = fastest.max(rate.abs().to_bits());
            }
        }
    }
    (longest, fastest)
}

/// Stage 2 for one axis of one row (the axes are independent).
#[allow(clippy::too_many_arguments)]
fn integrate_axis(
    m: &Motion,
    axis: usize,
    x: &[f32],
    v: &[f32],
    f: &[f32],
    inv_mass: &[f32],
    x1: &mut [f32],
    v1: &mut [f32],
) {
    let n = x.len();
    let (v, f, x1, v1) = (&v[..n], &f[..n], &mut x1[..n], &mut v1[..n]);
    let inv_m = &inv_mass[..n];
    let (g, wind, h, drag, cap) = (m.gravity[axis], m.wind[axis], m.h, m.drag, m.max_drag_rate);
    // The same expression, in the same order, as the GPU kernel's.
    match m.integrator {
        Integrator::SymplecticEuler => {
            for t in 0..n {
                let a = f[t] * inv_m[t] + g - (drag * inv_m[t]).min(cap) * (v[t] - wind);
                let vn = v[t] + a * h;
                v1[t] = vn;
                x1[t] = x[t] + vn * h;
            }
        }
        Integrator::Vbd => unreachable!("VBD integrates in step/vbd.rs"),
        Integrator::Paper => {
            let half_h2 = 0.5 * h * h;
            for t in 0..n {
                let a = f[t] * inv_m[t] + g - (drag * inv_m[t]).min(cap) * (v[t] - wind);
                x1[t] = x[t] + v[t] * h + a * half_h2;
                v1[t] = v[t] + a * h;
            }
        }
    }
}

/// Stage 4 (the walls) for one row: clamp into the room, reflect the normal velocity, then friction.
/// A particle that started the integration (`old`) on a wall rests on it: it does not
/// bounce off it, nor does a hit slower than [`resting_speed`].
fn collide_walls(m: &Motion, out: &mut RowOut<'_>, old: [&[f32]; 3], impulse: &mut [Vec<f32>; 3]) {
    let [ix, iy, iz] = impulse;
    let [ox, oy, oz] = old;
    let axes = [
        (
            &mut *out.x,
            &mut *out.vx,
            ix,
            ox,
            m.room.min.x,
            m.room.max.x,
        ),
        (
            &mut *out.y,
            &mut *out.vy,
            iy,
            oy,
            m.room.min.y,
            m.room.max.y,
        ),
        (
            &mut *out.z,
            &mut *out.vz,
            iz,
            oz,
            m.room.min.z,
            m.room.max.z,
        ),
    ];
    // Normal impulse (per unit mass) of each axis' bounce, for the friction below.
    for (x, v, impulse, x0, lo, hi) in axes {
        let n = x.len();
        let (v, impulse, x0) = (&mut v[..n], &mut impulse[..n], &x0[..n]);
        for t in 0..n {
            let p = x[t];
            // `&` and `|`, not `&&` and `||`: every operand is evaluated, so the loop
            // compiles to selects, not masked loads and stores (microcoded on AMD Zen 2,
            // where they made this stage 16 % of the step).
            let vt = v[t];
            let hit = ((p < lo) & (vt < 0.0)) | ((p > hi) & (vt > 0.0));
            x[t] = if p < lo {
                lo
            } else if p > hi {
                hi
            } else {
                p
            };
            let e = m.restitution_of_hit(vt, x0[t], lo, hi);
            impulse[t] = if hit { (1.0 + e) * vt.abs() } else { 0.0 };
            v[t] = if hit { -e * vt } else { vt };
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
fn row_stats(out: &RowOut<'_>, old: [&[f32]; 3], springs: SpringExtremes) -> RowStats {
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
        springs,
        largest_move: f32::from_bits(moved2).sqrt(),
        finite: bad == 0,
    }
}

/// Smallest and largest value, eight lanes at a time, on integer keys that order like the
/// floats ([`ordered_key`]): an integer minimum is one instruction with no NaN handling,
/// where `f32::min` compiled to compares, packs and blends (5 % of the step at 100³).
fn min_max(v: &[f32]) -> (f32, f32) {
    const L: usize = 8;
    let mut lo = [ordered_key(f32::INFINITY); L];
    let mut hi = [ordered_key(f32::NEG_INFINITY); L];
    let chunks = v.chunks_exact(L);
    let rest = chunks.remainder();
    for c in chunks {
        for l in 0..L {
            let key = ordered_key(c[l]);
            lo[l] = lo[l].min(key);
            hi[l] = hi[l].max(key);
        }
    }
    let keys = || rest.iter().map(|&x| ordered_key(x));
    let lo = lo.into_iter().chain(keys()).min().unwrap_or_default();
    let hi = hi.into_iter().chain(keys()).max().unwrap_or_default();
    (from_ordered_key(lo), from_ordered_key(hi))
}

/// An integer that orders like the float (−0 just below +0; a NaN above +∞, or below −∞
/// with its sign bit set: rows with one are not finite and fail the step anyway).
#[inline(always)]
fn ordered_key(x: f32) -> i32 {
    flip_below_zero(x.to_bits() as i32)
}

/// [`ordered_key`]'s inverse.
#[inline(always)]
fn from_ordered_key(k: i32) -> f32 {
    f32::from_bits(flip_below_zero(k) as u32)
}

/// Negative values' bits but the sign flipped, so that they count down: its own inverse.
#[inline(always)]
fn flip_below_zero(b: i32) -> i32 {
    b ^ (((b >> 31) as u32) >> 1) as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_drag_force_pulls_toward_the_target_and_damps() {
        let pull = ExternalForce::grab(0, Vec3::X, 500.0, 0.1);
        let f = pull.at(Vec3::ZERO, Vec3::ZERO);
        assert!((f - Vec3::new(50.0, 0.0, 0.0)).length() < 1e-5);
        let moving = ExternalForce::grab(0, Vec3::ZERO, 500.0, 0.1).at(Vec3::ZERO, Vec3::X);
        assert!(moving.x < 0.0, "it brakes a particle moving away");
        // A critically damped pull brings a free particle in without overshoot.
        let (mut x, mut v, dt, m) = (Vec3::ZERO, Vec3::ZERO, 1e-3, 0.1);
        let mut max_x = 0.0f32;
        for _ in 0..5000 {
            v += pull.at(x, v) / m * dt;
            x += v * dt;
            max_x = max_x.max(x.x);
        }
        assert!((x.x - 1.0).abs() < 1e-3 && max_x < 1.0 + 1e-3);
    }

    #[test]
    fn min_max_agrees_with_a_plain_fold_on_random_rows() {
        let mut seed = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            seed ^= seed << 13;
            seed ^= seed >> 7;
            seed ^= seed << 17;
            ((seed >> 40) as f32 / (1u64 << 24) as f32 - 0.5) * 7.0
        };
        for len in [1, 3, 8, 9, 100, 257] {
            let mut v: Vec<f32> = (0..len).map(|_| next()).collect();
            v[len / 2] = if len % 2 == 0 { -0.0 } else { 0.0 };
            let lo = v.iter().copied().fold(f32::INFINITY, f32::min);
            let hi = v.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            assert_eq!(min_max(&v), (lo, hi), "len {len}");
        }
        assert_eq!(min_max(&[]), (f32::INFINITY, f32::NEG_INFINITY));
        let bits = |(lo, hi): (f32, f32)| (lo.to_bits(), hi.to_bits());
        for zeros in [[-0.0, 0.0], [0.0, -0.0]] {
            assert_eq!(bits(min_max(&zeros)), bits((-0.0, 0.0)), "{zeros:?}");
        }
        assert_eq!(bits(min_max(&[-0.0; 11])), bits((-0.0, -0.0)));
        assert_eq!(min_max(&[-2.5, f32::INFINITY]), (-2.5, f32::INFINITY));
    }

    #[test]
    fn a_blow_up_of_the_large_step_solver_points_at_its_sweeps() {
        let what = Instability::NonFinite;
        let blow_up = |implicit| BlowUp {
            time: 0.5,
            step: 30,
            what,
            since: None,
            inside_estimate: true,
            implicit,
        };
        let vbd = blow_up(true).to_string();
        assert!(vbd.contains("raise solver.iterations"), "{vbd}");
        let explicit = blow_up(false).to_string();
        assert!(!explicit.contains("iterations"), "{explicit}");
    }
}
