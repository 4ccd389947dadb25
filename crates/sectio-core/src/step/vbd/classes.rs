//! The particles laid out by colour for the VBD sweeps, and the sweep over long runs
//! of particles of one colour at a time.
//!
//! # Layout
//!
//! The lattice's order, (ix, iy, iz) with iz contiguous, puts the particles of one
//! colour three places apart, so a sweep over them cannot load eight at once. Here
//! each of the 9 *classes* (ix mod 3, iy mod 3) has its own arrays, with the particles
//! at (u, v, w) = (ix / 3, iy / 3, iz / 3): a class *slab* u holds the three z-colours'
//! *planes* one after another; a plane holds its rows v one after another; a row holds
//! its particles (⌈nz / 3⌉ for z-colour 0, one fewer for the others where nz is not a
//! multiple of 3) between two halo slots. A particle's neighbour through bit b
//! then lies in one fixed class at one fixed offset from the particle's slot, the same
//! for every particle of a colour, so a whole plane is one run whose other ends are
//! another run: a spring's other ends load like its own ends, as the explicit step's
//! slab-long runs do. Slots with no particle (the halos, the shorter z-colours' last
//! slot, the rows and slabs past the lattice) are held and have no springs. Two margin
//! slabs before and after let the edge slabs' neighbour loads stay inside the arrays.
//!
//! What the sweeps read but do not change (positions and velocities at the step's
//! start, masses, springs, shares, held flags) is copied in per class once per
//! integration ([`Frozen`]); what they change (each particle's displacement and the
//! walls' reaction on it) lives in one array per class, [`PLANES`] planes per slab, so
//! that a thread owns a whole slab's chunk ([`Moving`]). The copies go back to the
//! lattice's order after the sweeps.
//!
//! # The sweep
//!
//! A class's slabs are independent (no spring joins two rows of one class), so its
//! phase is one parallel loop over its slabs; a slab sweeps its z-colours' planes in
//! order, so the 27 colours come in the order of the scalar sweep before this one and
//! each particle sees exactly the values it saw there. A plane goes from its first
//! particle to its last (the held slots before and after, most of a shape's absent
//! places, are left out: `scenes/sphere-cut.toml` under VBD at 100k particles, `sectio
//! bench --realtime`, went from 0.19-0.20× to 0.23-0.24× real time, a box's 0.31-0.33×
//! unchanged) in runs of up to
//! [`RUN`] slots, each spring direction one straight loop over the run's lanes, with
//! the absent springs selected away rather than skipped and the scalar update's
//! expressions in the same order: the result is bit-identical to that sweep (checked
//! when this one replaced it) and to itself on any number of threads. A lane whose free
//! Newton step leaves the room or comes out non-finite takes the scalar path for the
//! walls (`step_within_walls`); pulls are added lane by lane.

use glam::Vec3;
use rayon::prelude::*;

use super::{Motion, Special, SpringTable, SpringTables, Sym3};
use super::{in_room, per_unit, solve, step_within_walls};
use crate::lattice::{BITS, Lattice, OFFSETS};
use crate::state::{State, Vec3s, flags};
use crate::step::ExternalForce;

/// The most slots of a plane updated in one run of straight loops. LLVM vectorizes
/// loops of a run-time length but leaves their last SIMD width scalar, so runs are long;
/// the run's scratch ([`Lanes`]) is reused from run to run.
const RUN: usize = 256;

/// The planes of a slab's chunk of [`Moving`]: the displacement's x, y, z, then the
/// walls' reaction's x, y, z.
const PLANES: usize = 6;

/// Margin slabs before a class's first slab and after its last.
const MARGIN: usize = 2;

/// Where the particles of each class lie in its arrays (module docs).
#[derive(Clone, Copy, Default, PartialEq)]
struct Layout {
    dims: [usize; 3],
    /// Slabs of a class (⌈nx / 3⌉) and rows of a plane (⌈ny / 3⌉).
    slabs: usize,
    rows: usize,
    /// Slots of a row (⌈nz / 3⌉ and two halos), a plane and a slab.
    row: usize,
    plane: usize,
    slab: usize,
}

impl Layout {
    fn new(dims: [usize; 3]) -> Self {
        let rows = dims[1].div_ceil(3);
        let row = dims[2].div_ceil(3) + 2;
        Layout {
            dims,
            slabs: dims[0].div_ceil(3),
            rows,
            row,
            plane: rows * row,
            slab: 3 * rows * row,
        }
    }

    /// Slabs of a class, the margins included: a neighbour is one slab away at most,
    /// and its shift within the slab reaches into the next one.
    fn all_slabs(&self) -> usize {
        self.slabs + 2 * MARGIN
    }

    /// Slots of a class's [`Frozen`] arrays.
    fn len(&self) -> usize {
        self.all_slabs() * self.slab
    }

    /// The class of lattice place (ix, iy, iz) and its slot in that class's arrays.
    fn slot(&self, [ix, iy, iz]: [usize; 3]) -> (usize, usize) {
        let class = 3 * (ix % 3) + iy % 3;
        (
            class,
            (MARGIN + ix / 3) * self.slab + self.in_slab([iy, iz]),
        )
    }

    /// The slot of lattice place (·, iy, iz) within its class slab.
    fn in_slab(&self, [iy, iz]: [usize; 2]) -> usize {
        (iz % 3) * self.plane + (iy / 3) * self.row + 1 + iz / 3
    }

    /// The lattice's slab ix of class `class`'s slab `s` (margins included), if it lies
    /// in the lattice.
    fn lattice_slab(&self, class: usize, s: usize) -> Option<usize> {
        let ix = class / 3 + 3 * s.checked_sub(MARGIN)?;
        (s < self.slabs + MARGIN && ix < self.dims[0]).then_some(ix)
    }

    /// The lattice places of class `class` in lattice slab `ix`, with their slots within
    /// their class slab.
    fn places(&self, class: usize, ix: usize) -> impl Iterator<Item = ([usize; 3], usize)> {
        let [_, ny, nz] = self.dims;
        let layout = *self;
        (class % 3..ny)
            .step_by(3)
            .flat_map(move |iy| (0..nz).map(move |iz| ([ix, iy, iz], layout.in_slab([iy, iz]))))
    }

    /// Where the neighbour through bit `b` of a particle of class `class` and z-colour
    /// `az` lies: its class, how many slabs away, and its slot's shift within the slab.
    fn neighbour(&self, class: usize, az: usize, b: usize) -> Neighbour {
        let [dx, dy, dz] = OFFSETS[b];
        let split = |a: usize, d: i32| {
            let t = a as i32 + d;
            (t.rem_euclid(3) as usize, t.div_euclid(3) as isize)
        };
        let (nax, qx) = split(class / 3, dx);
        let (nay, qy) = split(class % 3, dy);
        let (naz, qz) = split(az, dz);
        let (plane, row) = (self.plane as isize, self.row as isize);
        Neighbour {
            class: 3 * nax + nay,
            dslab: qx,
            shift: (naz as isize - az as isize) * plane + qy * row + qz,
        }
    }
}

#[derive(Clone, Copy, Default)]
struct Neighbour {
    class: usize,
    dslab: isize,
    shift: isize,
}

/// What the sweeps read of one class, at its slots ([`Layout`]).
#[derive(Default)]
struct Frozen {
    /// The positions x(t).
    pos: [Vec<f32>; 3],
    /// The velocities v(t).
    vel: [Vec<f32>; 3],
    mass: Vec<f32>,
    alive: Vec<u32>,
    /// 1 where the sweeps leave the slot alone: a held particle or no particle.
    held: Vec<u8>,
    /// The shares of the even bits' springs ([`SpringShares`]).
    shares: [Vec<u8>; 12],
}

impl Frozen {
    /// Every slot of `len` without a particle: held, no springs.
    fn reset(&mut self, len: usize) {
        for a in self.pos.iter_mut().chain(&mut self.vel) {
            reset(a, len, 0.0);
        }
        reset(&mut self.mass, len, 0.0);
        reset(&mut self.alive, len, 0);
        reset(&mut self.held, len, 1);
        for s in &mut self.shares {
            reset(s, len, 0);
        }
    }
}

/// Bytes of the class layout's arrays for a lattice of `dims`: [`Frozen`]'s 45 per slot
/// (positions, velocities, mass, springs, the held flag, 12 shares) and [`Moving`]'s 24,
/// in each of the 9 classes.
pub(super) fn layout_bytes(dims: [usize; 3]) -> u64 {
    9 * Layout::new(dims).len() as u64 * (45 + 4 * PLANES as u64)
}

/// What the sweeps change of one class: per slab, [`PLANES`] planes of `slab` slots.
#[derive(Default)]
struct Moving(Vec<f32>);

/// A pull on the particle at `slot` of class `class`.
struct Pull {
    class: usize,
    slot: usize,
    force: ExternalForce,
}

/// The class layout and its arrays, kept between integrations.
#[derive(Default)]
pub(super) struct Classes {
    layout: Layout,
    frozen: [Frozen; 9],
    moving: [Moving; 9],
    /// The pulls, in the order of their slots (and of the specials for one particle).
    pulls: Vec<Pull>,
}

impl Classes {
    /// Copy the state in, with the sweeps' start: the inertial guess d = h·v(t) (x(t) +
    /// h·v(t), on the walls where it would leave the room), none for a held particle.
    ///
    /// Chen et al. start from the inertia plus an adaptive part of gravity (the
    /// particle's last acceleration along g, clamped to [0, |g|]). Measured on a stiff
    /// cantilever at 1/60 s (`tests/vbd.rs`'s history), that pumps energy into slow
    /// modes whenever the sweeps have not converged: the beam flapped to the floor. A
    /// start with the whole h²·g makes the resting state a fixed point only of fully
    /// converged sweeps (the cantilever rested at 6× its deflection). From the inertia
    /// alone, the resting state is a fixed point of any number of sweeps away from the
    /// walls, and a free particle falls exactly (its Newton step is exact), so this start
    /// is kept.
    pub(super) fn load(
        &mut self,
        lattice: &Lattice,
        m: &Motion,
        state: &State,
        specials: &[Special],
    ) {
        let layout = Layout::new(lattice.dims);
        // The slots with no particle keep what they were given here: held, no springs.
        let fresh = layout != self.layout;
        self.layout = layout;
        let share_planes: [&[u8]; 12] = std::array::from_fn(|e| state.shares.of_bit(2 * e));
        let mass = state.mass();
        self.frozen
            .par_iter_mut()
            .zip(self.moving.par_iter_mut())
            .enumerate()
            .for_each(|(class, (frozen, moving))| {
                if fresh {
                    frozen.reset(layout.len());
                    reset(&mut moving.0, layout.len() * PLANES, 0.0);
                }
                for s in 0..layout.all_slabs() {
                    let Some(ix) = layout.lattice_slab(class, s) else {
                        continue;
                    };
                    let chunk = &mut moving.0[s * layout.slab * PLANES..][..layout.slab * PLANES];
                    for (place, at) in layout.places(class, ix) {
                        let i = lattice.index(place);
                        let slot = s * layout.slab + at;
                        let (p, v) = (state.pos.get(i), state.vel.get(i));
                        for k in 0..3 {
                            frozen.pos[k][slot] = p[k];
                            frozen.vel[k][slot] = v[k];
                        }
                        frozen.mass[slot] = mass[i];
                        frozen.alive[slot] = state.alive[i];
                        let held = state.flags[i] & flags::HELD != 0;
                        frozen.held[slot] = u8::from(held);
                        for (to, from) in frozen.shares.iter_mut().zip(&share_planes) {
                            to[slot] = from[i];
                        }
                        let d = if held {
                            Vec3::ZERO
                        } else {
                            in_room(m, p, v * m.h)
                        };
                        for k in 0..3 {
                            chunk[k * layout.slab + at] = d[k];
                            chunk[(3 + k) * layout.slab + at] = 0.0;
                        }
                    }
                }
            });
        self.pulls = specials
            .iter()
            .map(|p| {
                let (class, slot) = layout.slot(lattice.coords(p.particle));
                Pull {
                    class,
                    slot,
                    force: p.force,
                }
            })
            .collect();
        self.pulls.sort_by_key(|p| (p.class, p.slot));
    }

    /// Copy the displacements `d` and the walls' reactions back, in the lattice's
    /// order: each lattice row gathers its particles from its class slab.
    pub(super) fn store(&self, lattice: &Lattice, d: &mut Vec3s, reaction: &mut Vec3s) {
        let layout = self.layout;
        let [_, ny, nz] = lattice.dims;
        crate::step::chunks_of(d, reaction, nz)
            .enumerate()
            .for_each(|(row, out)| {
                let (ix, iy) = (row / ny, row % ny);
                let (class, first) = layout.slot([ix, iy, 0]);
                let s = first / layout.slab;
                let chunk =
                    &self.moving[class].0[s * layout.slab * PLANES..][..layout.slab * PLANES];
                let mut planes = [out.x, out.y, out.z, out.vx, out.vy, out.vz];
                for iz in 0..nz {
                    let at = layout.in_slab([iy, iz]);
                    for (k, plane) in planes.iter_mut().enumerate() {
                        plane[iz] = chunk[k * layout.slab + at];
                    }
                }
            });
    }

    /// One Gauss-Seidel sweep over all 27 colours.
    pub(super) fn sweep(&mut self, lattice: &Lattice, tables: &SpringTables, m: &Motion) {
        let layout = self.layout;
        for class in 0..9 {
            let (before, rest) = self.moving.split_at_mut(class);
            let (mine, after) = rest.split_first_mut().expect("nine classes");
            let others: [Option<&[f32]>; 9] = std::array::from_fn(|c| match c.cmp(&class) {
                std::cmp::Ordering::Less => Some(&before[c].0[..]),
                std::cmp::Ordering::Greater => Some(&after[c - class - 1].0[..]),
                std::cmp::Ordering::Equal => None,
            });
            let lo = self.pulls.partition_point(|p| p.class < class);
            let hi = self.pulls.partition_point(|p| p.class <= class);
            let sweep = ClassSweep {
                layout,
                class,
                frozen: &self.frozen,
                others,
                plan: std::array::from_fn(|az| {
                    std::array::from_fn(|b| layout.neighbour(class, az, b))
                }),
                pulls: &self.pulls[lo..hi],
                m,
            };
            mine.0
                .par_chunks_mut(layout.slab * PLANES)
                .enumerate()
                .for_each_init(Lanes::new, |lanes, (s, chunk)| {
                    let Some(ix) = layout.lattice_slab(class, s) else {
                        return;
                    };
                    let table = tables.of_slab(lattice, ix);
                    let held = &self.frozen[class].held[s * layout.slab..(s + 1) * layout.slab];
                    for az in 0..3 {
                        // From the plane's first particle to its last: the held slots
                        // before and after (a shape's absent places) need no update.
                        let plane = &held[az * layout.plane..(az + 1) * layout.plane];
                        let (Some(first), Some(last)) = (
                            plane.iter().position(|&h| h == 0),
                            plane.iter().rposition(|&h| h == 0),
                        ) else {
                            continue;
                        };
                        let span = az * layout.plane + first..az * layout.plane + last + 1;
                        for at in span.clone().step_by(RUN) {
                            let n = RUN.min(span.end - at);
                            sweep.run(s, table, chunk, az, at, n, lanes);
                        }
                    }
                });
        }
    }
}

/// `v` at length `len`, every entry `value`.
fn reset<T: Copy>(v: &mut Vec<T>, len: usize, value: T) {
    v.clear();
    v.resize(len, value);
}

/// What one class's phase reads.
struct ClassSweep<'a> {
    layout: Layout,
    class: usize,
    frozen: &'a [Frozen; 9],
    /// The other classes' [`Moving`] arrays (`None`: this class's, swept now).
    others: [Option<&'a [f32]>; 9],
    /// The neighbour of every bit, per z-colour.
    plan: [[Neighbour; BITS]; 3],
    /// This class's pulls.
    pulls: &'a [Pull],
    m: &'a Motion,
}

/// The lanes of one run, as [`ClassSweep::run`] computes them: the displacements at
/// the start (`di`) and their velocities (`vi`), the forces and Hessians, the Newton
/// steps' results and whether each stayed inside the room. One per rayon job
/// (`for_each_init`), reused for all its runs.
struct Lanes {
    di: [[f32; RUN]; 3],
    vi: [[f32; RUN]; 3],
    f: [[f32; RUN]; 3],
    hess: [[f32; RUN]; 6],
    next: [[f32; RUN]; 3],
    free: [bool; RUN],
}

impl Lanes {
    fn new() -> Box<Self> {
        Box::new(Lanes {
            di: [[0.0; RUN]; 3],
            vi: [[0.0; RUN]; 3],
            f: [[0.0; RUN]; 3],
            hess: [[0.0; RUN]; 6],
            next: [[0.0; RUN]; 3],
            free: [false; RUN],
        })
    }
}

impl ClassSweep<'_> {
    /// The Newton steps of the `n` (at most [`RUN`]) slots of z-colour `az` from slot
    /// `at` of slab `s`, whose [`Moving`] chunk is `chunk`: the scalar sweep's update
    /// (`vbd.rs`'s module docs), lane by lane in straight loops.
    #[allow(clippy::too_many_arguments)]
    fn run(
        &self,
        s: usize,
        table: &SpringTable,
        chunk: &mut [f32],
        az: usize,
        at: usize,
        n: usize,
        lanes: &mut Lanes,
    ) {
        let (layout, m) = (self.layout, self.m);
        let own = &self.frozen[self.class];
        let slot = s * layout.slab + at;
        let held = &own.held[slot..slot + n];
        if held.iter().all(|&h| h != 0) {
            return;
        }
        let inv_h = 1.0 / m.h;
        for (k, d) in lanes.di.iter_mut().enumerate() {
            d[..n].copy_from_slice(&chunk[k * layout.slab + at..][..n]);
        }
        let xt = own.pos.each_ref().map(|a| &a[slot..slot + n]);
        let own_lanes = Own {
            n,
            m,
            mass: &own.mass[slot..slot + n],
            vt: own.vel.each_ref().map(|a| &a[slot..slot + n]),
            xt,
        };
        let Lanes {
            di,
            vi,
            f,
            hess,
            next,
            free,
        } = lanes;
        start(&own_lanes, di, vi, f, hess);
        let alive = &own.alive[slot..slot + n];
        for b in 0..BITS {
            let plan = self.plan[az][b];
            let far = &self.frozen[plan.class];
            let j_slot = (slot as isize + plan.dslab * layout.slab as isize + plan.shift) as usize;
            let xj = far.pos.each_ref().map(|a| &a[j_slot..j_slot + n]);
            let (source, from) = match self.others[plan.class] {
                Some(moving) => {
                    let base = (s as isize + plan.dslab) as usize * layout.slab * PLANES;
                    (moving, (base as isize + at as isize + plan.shift) as usize)
                }
                None => (&*chunk, (at as isize + plan.shift) as usize),
            };
            let dj = std::array::from_fn(|k| &source[from + k * layout.slab..][..n]);
            let share = if b.is_multiple_of(2) {
                &own.shares[b / 2][slot..slot + n]
            } else {
                &far.shares[(b ^ 1) / 2][j_slot..j_slot + n]
            };
            let ends = Ends {
                n,
                bit: 1u32 << b,
                stiffness: table.stiffness[b],
                damping: table.damping[b],
                rest: table.rest[b],
                inv_h,
                alive,
                share,
                xj,
                xt,
                dj,
                di: di.each_ref().map(|a| &a[..n]),
            };
            add_springs(&ends, f, hess);
        }
        let lo = self.pulls.partition_point(|p| p.slot < slot);
        for p in self.pulls[lo..].iter().take_while(|p| p.slot < slot + n) {
            let l = p.slot - slot;
            let xi = lane(&xt, l) + lane(di, l);
            let e = &p.force;
            let pull = e.at(xi, lane(vi, l));
            let stiff = e.stiffness + e.damping * inv_h;
            for k in 0..3 {
                f[k][l] += pull[k];
                hess[k][l] += stiff;
            }
        }
        newton(&own_lanes, di, f, hess, next, free);
        for l in 0..n {
            if held[l] != 0 {
                continue;
            }
            let mut reaction = [0.0; 3];
            if !free[l] {
                let hess = Sym3(std::array::from_fn(|e| hess[e][l]));
                let last = std::array::from_fn(|k| chunk[(3 + k) * layout.slab + at + l]);
                let (xt, di, f) = (lane(&xt, l), lane(di, l), lane(f, l));
                let (d, r) = step_within_walls(m, xt, di, hess, f, last.into());
                (next[0][l], next[1][l], next[2][l]) = (d.x, d.y, d.z);
                reaction = r.to_array();
            }
            for k in 0..3 {
                chunk[k * layout.slab + at + l] = next[k][l];
                chunk[(3 + k) * layout.slab + at + l] = reaction[k];
            }
        }
    }
}

/// Lane `l` of the three axes' arrays `a`.
#[inline(always)]
fn lane<A: AsRef<[f32]>>(a: &[A; 3], l: usize) -> Vec3 {
    Vec3::new(a[0].as_ref()[l], a[1].as_ref()[l], a[2].as_ref()[l])
}

/// What a run's own particles bring to [`start`] and [`newton`], `n` lanes each.
struct Own<'a> {
    n: usize,
    m: &'a Motion,
    mass: &'a [f32],
    vt: [&'a [f32]; 3],
    xt: [&'a [f32]; 3],
}

/// Each lane's velocity `vi` at its displacement `di`, and its force and Hessian before
/// the springs: inertia toward y = x(t) + h·v(t), gravity, drag (−∂G/∂x and its
/// diagonal).
#[inline(never)]
fn start(
    o: &Own,
    di: &[[f32; RUN]; 3],
    vi: &mut [[f32; RUN]; 3],
    f: &mut [[f32; RUN]; 3],
    hess: &mut [[f32; RUN]; 6],
) {
    let (n, m) = (o.n, o.m);
    let (h, inv_h) = (m.h, 1.0 / m.h);
    let mass = &o.mass[..n];
    for k in 0..3 {
        let (v, f, d, vt) = (&mut vi[k][..n], &mut f[k][..n], &di[k][..n], &o.vt[k][..n]);
        let (g, wind) = (m.gravity[k], m.wind[k]);
        for l in 0..n {
            let inertia = mass[l] * inv_h * inv_h;
            v[l] = d[l] * inv_h;
            f[l] = inertia * (vt[l] * h - d[l]) + mass[l] * g - m.drag * (v[l] - wind);
        }
    }
    for diagonal in &mut hess[..3] {
        for (d, &mass) in diagonal[..n].iter_mut().zip(mass) {
            let inertia = mass * inv_h * inv_h;
            *d = inertia + m.drag * inv_h;
        }
    }
    for off_diagonal in &mut hess[3..] {
        off_diagonal[..n].fill(0.0);
    }
}

/// Each lane's free Newton step, `next` = di + H⁻¹·f, and whether it ends inside the
/// room (`free`; a non-finite step does not).
#[inline(never)]
fn newton(
    o: &Own,
    di: &[[f32; RUN]; 3],
    f: &[[f32; RUN]; 3],
    hess: &[[f32; RUN]; 6],
    next: &mut [[f32; RUN]; 3],
    free: &mut [bool; RUN],
) {
    let (n, room) = (o.n, o.m.room);
    for l in 0..n {
        let step = solve(
            std::array::from_fn(|e| hess[e][l]),
            [f[0][l], f[1][l], f[2][l]],
        );
        let mut inside = true;
        for k in 0..3 {
            next[k][l] = di[k][l] + step[k];
            let x = o.xt[k][l] + next[k][l];
            inside &= (x >= room.min[k]) & (x <= room.max[k]);
        }
        free[l] = inside;
    }
}

/// One spring direction's ends on the lanes of a run: the particles' own (`xt`,
/// `di`) and the other ends' (`xj`, `dj`), `n` lanes each.
struct Ends<'a> {
    n: usize,
    bit: u32,
    stiffness: f32,
    damping: f32,
    rest: f32,
    inv_h: f32,
    alive: &'a [u32],
    share: &'a [u8],
    xj: [&'a [f32]; 3],
    xt: [&'a [f32]; 3],
    dj: [&'a [f32]; 3],
    di: [&'a [f32]; 3],
}

/// Add the springs `e` describes to the lanes' forces `f` and Hessians `hess`: the
/// scalar sweep's spring terms, each lane's spring selected away where it is absent or
/// of no length. Not inlined: as a function of its own, with `f` and `hess` known not
/// to alias the ends, the loop vectorizes (inlined into [`ClassSweep::run`], LLVM left
/// it scalar).
#[inline(never)]
fn add_springs(e: &Ends, f: &mut [[f32; RUN]; 3], hess: &mut [[f32; RUN]; 6]) {
    let n = e.n;
    let [fx, fy, fz] = f.each_mut().map(|a| &mut a[..n]);
    let [hxx, hyy, hzz, hxy, hxz, hyz] = hess.each_mut().map(|a| &mut a[..n]);
    let ([pjx, pjy, pjz], [pix, piy, piz]) = (e.xj.map(|a| &a[..n]), e.xt.map(|a| &a[..n]));
    let ([djx, djy, djz], [dix, diy, diz]) = (e.dj.map(|a| &a[..n]), e.di.map(|a| &a[..n]));
    let (alive, share) = (&e.alive[..n], &e.share[..n]);
    let [k0, ch0] = per_unit(e.stiffness, e.damping, e.inv_h);
    let rest = e.rest;
    for l in 0..n {
        let (rx, ry, rz) = (djx[l] - dix[l], djy[l] - diy[l], djz[l] - diz[l]);
        let dx = (pjx[l] - pix[l]) + rx;
        let dy = (pjy[l] - piy[l]) + ry;
        let dz = (pjz[l] - piz[l]) + rz;
        let len = (dx * dx + dy * dy + dz * dz).sqrt();
        // As the scalar sweep's `if len <= 0.0 { continue }` (a NaN goes on).
        let on = (alive[l] & e.bit != 0) & ((len > 0.0) | len.is_nan());
        let inv_len = 1.0 / len;
        let (nx, ny, nz) = (dx * inv_len, dy * inv_len, dz * inv_len);
        let units = f32::from(share[l]);
        let (k, ch) = (k0 * units, ch0 * units);
        let along = k * (len - rest) + ch * (rx * nx + ry * ny + rz * nz);
        let transverse = k * (1.0 - rest * inv_len).max(0.0);
        let a = k + ch - transverse;
        // x + (−0) is x, bit for bit, for every x: the absent spring adds nothing, and
        // every lane is stored (a select of the sum would become a masked store).
        let term = |t: f32| if on { t } else { -0.0 };
        fx[l] += term(along * nx);
        fy[l] += term(along * ny);
        fz[l] += term(along * nz);
        hxx[l] += term(a * nx * nx + transverse);
        hyy[l] += term(a * ny * ny + transverse);
        hzz[l] += term(a * nz * nz + transverse);
        hxy[l] += term(a * nx * ny);
        hxz[l] += term(a * nx * nz);
        hyz[l] += term(a * ny * nz);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every place has its own slot, the slabs' places are the lattice's, and every
    /// neighbour through every bit lies where the plan says, for lattices of every
    /// size mod 3.
    #[test]
    fn the_plan_finds_every_neighbour() {
        for dims in [
            [7, 8, 5],
            [4, 3, 10],
            [3, 5, 1],
            [9, 4, 13],
            [2, 1, 3],
            [1, 2, 6],
            [5, 7, 3],
        ] {
            let layout = Layout::new(dims);
            let mut seen = std::collections::HashSet::new();
            let mut places = 0;
            for class in 0..9 {
                for s in 0..layout.all_slabs() {
                    let Some(ix) = layout.lattice_slab(class, s) else {
                        continue;
                    };
                    for (place, at) in layout.places(class, ix) {
                        assert_eq!(layout.slot(place), (class, s * layout.slab + at));
                        places += 1;
                    }
                }
            }
            assert_eq!(places, dims.iter().product::<usize>());
            // Every run's slices, the halo and padding lanes included, stay inside the
            // arrays for every bit (`run` slices them; out of bounds would panic).
            for class in 0..9 {
                for s in
                    (0..layout.all_slabs()).filter(|&s| layout.lattice_slab(class, s).is_some())
                {
                    for az in 0..3 {
                        let plane = az * layout.plane..(az + 1) * layout.plane;
                        for at in plane.clone().step_by(RUN) {
                            let n = RUN.min(plane.end - at);
                            for b in 0..BITS {
                                let plan = layout.neighbour(class, az, b);
                                let j = (s * layout.slab + at) as isize
                                    + plan.dslab * layout.slab as isize
                                    + plan.shift;
                                assert!(j >= 0 && j as usize + n <= layout.len(), "{dims:?}");
                                let moving = (s as isize + plan.dslab)
                                    * (layout.slab * PLANES) as isize
                                    + at as isize
                                    + plan.shift;
                                let last = moving as usize + (PLANES - 1) * layout.slab + n;
                                assert!(moving >= 0 && last <= layout.len() * PLANES, "{dims:?}");
                            }
                        }
                    }
                }
            }
            let inside = |p: [i32; 3]| (0..3).all(|k| p[k] >= 0 && (p[k] as usize) < dims[k]);
            for ix in 0..dims[0] {
                for iy in 0..dims[1] {
                    for iz in 0..dims[2] {
                        let (class, slot) = layout.slot([ix, iy, iz]);
                        assert!(
                            seen.insert((class, slot)),
                            "{dims:?}: two places at one slot"
                        );
                        for (b, o) in OFFSETS.iter().enumerate() {
                            let p = [ix as i32 + o[0], iy as i32 + o[1], iz as i32 + o[2]];
                            if !inside(p) {
                                continue;
                            }
                            let plan = layout.neighbour(class, iz % 3, b);
                            // The sweep reads a neighbour of its own class from its
                            // own slab's chunk, and never one of its own colour.
                            if plan.class == class {
                                assert_eq!(plan.dslab, 0, "{dims:?} bit {b}");
                                assert_ne!(p[2] as usize % 3, iz % 3, "{dims:?} bit {b}");
                            }
                            let j = slot as isize + plan.dslab * layout.slab as isize + plan.shift;
                            let want = layout.slot(p.map(|c| c as usize));
                            assert_eq!((plan.class, j as usize), want, "{dims:?} bit {b}");
                        }
                    }
                }
            }
        }
    }
}
