//! Particle contacts: pieces and objects collide, a body does not pass through itself.
//!
//! # Method
//!
//! Every particle is a sphere of radius r (default p/2, `[contacts] radius`); two spheres
//! that overlap are pushed apart once per integration, after the walls and before the
//! blades as obstacles, by an XPBD contact (Macklin, Müller and Chentanez 2016): for the
//! pair's gap C = |xᵢ − xⱼ| − d < 0 (d = 2r) the multiplier
//!
//! Δλ = (−C − γ·n·Δrel) / ((1 + γ)(wᵢ + wⱼ) + α/h²),  γ = α·β/h,
//!
//! with n the unit normal from j to i, Δrel the pair's relative displacement in the
//! integration, w the inverse masses, α the compliance [m/N] and β the damping [N·s/m]
//! (`[contacts] compliance`, `damping`; α = 0 is a rigid contact and β then does nothing),
//! λ the pair's multiplier accumulated over the passes of one integration (the α/h²·λ
//! term is left out of the formula above for brevity; [`pair_correction`] has it).
//! Particle i moves by wᵢ·Δλ·n, and Coulomb friction (`[contacts] friction`, μ) takes out
//! its share wᵢ/(wᵢ + wⱼ) of the relative tangential displacement, at most μ times the
//! normal correction (Macklin et al. 2014): static below that, sliding above it. The
//! velocity changes by the correction over h, but only by the part of the overlap that
//! arose in this integration: an overlap left from before (a particle among several
//! contacts gets a share of each) is pushed out without a kick, or every push would add
//! energy. So a rigid contact is perfectly inelastic and contacts never add energy (a
//! resting stack keeps 1e-7 of its drop's energy, `tests/contacts.rs`).
//!
//! All pairs are solved at once (Jacobi), `[contacts] iterations` times (default 4: one
//! pass leaves a stack of three boxes buzzing at 1e-3 of its drop's energy, four settle it
//! below 1e-6), and each pair's correction is scaled by 1/max(nᵢ, nⱼ), n being the
//! number of contacts of each end: no particle moves further than its deepest contact
//! asks, and the two ends of a pair get equal and opposite impulses, so momentum is
//! conserved exactly (up to rounding).
//!
//! # Which pairs
//!
//! Particles of different objects and of different pieces always collide. Within one
//! piece (self-contact), a pair of lattice neighbours at rest (the 24 spring offsets) is
//! exempt, and any other pair collides at min(d, its rest distance), so nothing starts out
//! pressed together (Ten Minute Physics' self-collision rule). With d ≤ p·√3 every pair of a
//! body at rest is at least d apart, so an uncut body at rest feels no contact.
//!
//! One radius serves every object, half the smallest spacing by default: an object much
//! coarser than another (spacing P > √2·p) leaves gaps between its surface spheres that
//! the finer one's particles can slip into. Within a piece, a pair that was joined at rest
//! stays exempt after the blade broke its spring, so the two faces of a slit that does not
//! cut a piece off do not push on each other (the rule: such pairs start closer
//! than the contact distance).
//!
//! # Broad phase: a sorted spatial hash and partner lists with a skin
//!
//! Only particles that can touch anything are hashed: the *candidates* ([`Candidates`]),
//! the particles on a body's outer layer and both ends of every spring a blade broke
//! (kept up to date from the cut's report). A particle inside a body is surrounded by
//! springs and candidates on every side, so anything that reaches it meets a candidate
//! first; but a mass-spring lattice has no volume term, and a body soft for its height can
//! have its layers slide through each other far from any surface, so every particle of a
//! [`crushable`] body is a candidate. Each candidate falls in the cubic cell of side
//! d·(1 + [`SKIN`]) that holds it; cells are hashed ([`cell_hash`]) into a table of
//! 2ⁿ ≥ 2·candidates buckets, and a counting sort orders the candidates by (bucket,
//! particle). A candidate keeps as partners the candidates within d·(1 + SKIN) in the 27
//! cells around its own (checking that an entry of a bucket really lies in the cell asked
//! for: two cells may share a bucket), in that fixed order.
//!
//! The lists hold every pair closer than d for as long as no particle has moved more than
//! half the skin since they were made: the CPU remakes them when the sum of each
//! integration's largest move (the step measures it anyway) and of the contacts' own
//! largest push reaches that, or when the candidates or the pieces change. A falling box
//! at 1 m/s with p = 5 cm remakes them every 125 steps; a body at rest almost never. The
//! GPU, which does not read the moves back, remakes them every integration.
//!
//! # Decision: gather, never scatter
//!
//! Each candidate sums the corrections of its own contacts, in the fixed order of its
//! partner list, so the result is bit-identical for any number of threads; the GPU does
//! the same, with integer atomics only to count the buckets. The table's size decides
//! which cells share a bucket, never the order a candidate meets its partners in.

use glam::{IVec3, Vec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::lattice::Lattice;
use crate::params::{Params, Room};
use crate::state::{State, Vec3s};

/// How particles touch (the scene's `[contacts]` table).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Contacts {
    /// Whether particles collide with each other at all. Default true.
    pub enabled: bool,
    /// Radius r of every particle's contact sphere \[m\]; None: half the smallest spacing.
    pub radius: Option<f32>,
    /// Compliance α of a contact [m/N], ≥ 0. Default 0 (rigid).
    pub compliance: f32,
    /// Damping β of a compliant contact [N·s/m], ≥ 0. Default 0.
    pub damping: f32,
    /// Coulomb friction coefficient μ between particles, ≥ 0. Default 0.3.
    pub friction: f32,
    /// Jacobi passes over the contacts per integration, ≥ 1. Default 4.
    pub iterations: u32,
}

impl Default for Contacts {
    fn default() -> Self {
        Contacts {
            enabled: true,
            radius: None,
            compliance: 0.0,
            damping: 0.0,
            friction: 0.3,
            iterations: 4,
        }
    }
}

impl Contacts {
    /// The contact radius r on `lattice` \[m\].
    pub fn radius_on(&self, lattice: &Lattice) -> f32 {
        self.radius.unwrap_or(0.5 * lattice.spacing)
    }

    /// The distance d = 2r below which two particles touch \[m\].
    pub fn distance(&self, lattice: &Lattice) -> f32 {
        2.0 * self.radius_on(lattice)
    }
}

/// The particles that can touch anything (module docs), in ascending order, with a
/// generation, unique in the process, that changes whenever they or the pieces they
/// belong to change (for an engine or a solver that keeps a copy).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Candidates {
    list: Vec<u32>,
    generation: u64,
}

/// A body whose own weight compresses it by more than this (ρ·g·H / E) may fold inside,
/// so all its particles are contact candidates ([`crushable`]).
pub const CRUSHABLE_SAG: f32 = 0.1;

/// Whether body `k` is so soft for its height that its own weight may fold its inside
/// through itself: ρ·g·H / E > [`CRUSHABLE_SAG`] (H its height along gravity, E its
/// Young's modulus). A mass-spring lattice has no volume term, so a column squeezed by
/// tens of percent can have its layers slide through each other far from any surface;
/// then every particle of the body takes part in contacts, not only its outer layer.
pub fn crushable(lattice: &Lattice, k: usize, params: &Params) -> bool {
    let body = &lattice.bodies()[k];
    let p = lattice.body_params(k, params);
    let g = params.world.gravity;
    if g == Vec3::ZERO {
        return false;
    }
    let height = body.size().dot(g.normalize()).abs();
    let density = p.interior_mass / body.spacing.powi(3);
    let e = p.material.elastic(body.spacing).youngs_modulus as f32;
    // No stiffness at all (or none that is a number) holds nothing up.
    e.is_nan() || e <= 0.0 || density * g.length() * height / e > CRUSHABLE_SAG
}

impl Candidates {
    /// The candidates of a state: particles on the outer layer of their body, those
    /// missing a spring they have at rest (a cut went by), and every particle of a
    /// [`crushable`] body.
    pub fn of_state(lattice: &Lattice, params: &Params, state: &State) -> Self {
        let whole: Vec<bool> = (0..lattice.bodies().len())
            .map(|k| crushable(lattice, k, params))
            .collect();
        let list = (0..lattice.len())
            .into_par_iter()
            .filter(|&i| match lattice.body_coords(i) {
                None => false,
                Some((k, _)) => {
                    whole[k] || lattice.on_outside(i) || state.alive[i] != lattice.full_mask(i)
                }
            })
            .map(|i| i as u32)
            .collect();
        Candidates {
            list,
            generation: crate::cut::next_generation(),
        }
    }

    /// Add both ends of these broken springs.
    pub fn add_ends(&mut self, broken: &[(u32, u32)]) {
        let mut new: Vec<u32> = broken
            .iter()
            .flat_map(|&(a, b)| [a, b])
            .filter(|p| self.list.binary_search(p).is_err())
            .collect();
        if new.is_empty() {
            return;
        }
        new.sort_unstable();
        new.dedup();
        self.list.extend(new);
        self.list.sort_unstable();
        self.generation = crate::cut::next_generation();
    }

    /// The pieces changed (a copy of their ids must be refreshed).
    pub fn pieces_changed(&mut self) {
        self.generation = crate::cut::next_generation();
    }

    pub fn list(&self) -> &[u32] {
        &self.list
    }

    pub fn len(&self) -> usize {
        self.list.len()
    }

    pub fn is_empty(&self) -> bool {
        self.list.is_empty()
    }

    pub fn generation(&self) -> u64 {
        self.generation
    }
}

/// The bucket of cell `c` in a table of `mask + 1` buckets (a power of two); the GPU
/// kernel computes the same.
#[inline]
pub fn cell_hash(c: IVec3, mask: u32) -> u32 {
    let x = (c.x as u32).wrapping_mul(0x8da6_b343);
    let y = (c.y as u32).wrapping_mul(0xd816_3841);
    let z = (c.z as u32).wrapping_mul(0xcb1a_b31f);
    (x ^ y ^ z) & mask
}

/// The cell of a position, for cells of side 1 / `inv_cell`.
#[inline]
pub fn cell_of(x: Vec3, inv_cell: f32) -> IVec3 {
    let c = (x * inv_cell).floor();
    IVec3::new(c.x as i32, c.y as i32, c.z as i32)
}

/// Buckets in the table for `candidates` entries: the power of two ≥ 2·candidates
/// (at least 64).
pub fn table_size(candidates: usize) -> usize {
    (2 * candidates).next_power_of_two().max(64)
}

/// Whether grid offset `d` is one of the 24 spring offsets: ±1 on one or two axes, or ±2
/// on one.
#[inline]
pub fn rest_neighbours(d: IVec3) -> bool {
    let a = d.abs();
    let (ones, twos, more) = (
        (a.cmpeq(IVec3::ONE)).bitmask().count_ones(),
        (a.cmpeq(IVec3::splat(2))).bitmask().count_ones(),
        (a.cmpgt(IVec3::splat(2))).bitmask().count_ones(),
    );
    more == 0 && ((twos == 0 && (ones == 1 || ones == 2)) || (twos == 1 && ones == 0))
}

/// The partner lists reach this fraction of the contact distance farther than it (the
/// *skin*), so that they stay complete until some particle has moved half of that.
pub const SKIN: f32 = 0.5;

/// The constants of one contact solve.
#[derive(Clone, Copy, Debug)]
pub struct ContactConstants {
    pub distance: f32,
    /// The partner lists' reach d·(1 + [`SKIN`]), and 1 over it: the hash's cell side.
    pub reach: f32,
    pub inv_cell: f32,
    pub alpha_tilde: f32,
    pub gamma: f32,
    pub friction: f32,
    pub h: f32,
}

impl ContactConstants {
    pub fn new(contacts: &Contacts, lattice: &Lattice, h: f32) -> Self {
        let distance = contacts.distance(lattice);
        let reach = distance * (1.0 + SKIN);
        ContactConstants {
            distance,
            reach,
            inv_cell: 1.0 / reach,
            alpha_tilde: contacts.compliance / (h * h),
            gamma: contacts.compliance * contacts.damping / h,
            friction: contacts.friction,
            h,
        }
    }
}

/// One pair's correction of particle i: `position` moves it, `velocity` (over h)
/// changes its velocity; `lambda` is what the pair's multiplier grew by (times the
/// pair's scale).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Correction {
    pub position: Vec3,
    pub velocity: Vec3,
    pub lambda: f32,
}

/// The correction of particle i by its contact with j (module docs), scaled by `scale`:
/// `dx` = xᵢ − xⱼ at `dist` apart (`before` apart when the integration began), `rel` =
/// the pair's relative displacement in the integration, `limit` the distance they touch
/// at, `wi`, `wj` their inverse masses, `lambda` the pair's multiplier so far in this
/// integration (XPBD's α̃·λ term: a compliant contact converges to its compliance over the
/// passes). The GPU kernel computes the same, in the same order.
///
/// A rigid contact changes the velocity only by the part of the overlap that arose in
/// this integration: an overlap left from before (a particle held by several contacts
/// gets a share of each) is pushed out without a kick, or the push would add energy. A
/// compliant one is a spring: all of its push is its force's impulse.
#[inline]
#[allow(clippy::too_many_arguments)]
pub fn pair_correction(
    k: &ContactConstants,
    dx: Vec3,
    dist: f32,
    before: f32,
    limit: f32,
    rel: Vec3,
    wi: f32,
    wj: f32,
    lambda: f32,
    scale: f32,
) -> Correction {
    let w = wi + wj;
    if w <= 0.0 {
        return Correction::default();
    }
    let n = dx / dist;
    let depth = limit - dist;
    let along = n.dot(rel);
    let dlambda =
        (depth - k.alpha_tilde * lambda - k.gamma * along) / ((1.0 + k.gamma) * w + k.alpha_tilde);
    if dlambda <= 0.0 {
        return Correction::default();
    }
    let normal = n * (wi * dlambda);
    let old = (limit - before).max(0.0);
    let fresh = if k.alpha_tilde > 0.0 {
        1.0
    } else {
        ((depth - old) / depth).clamp(0.0, 1.0)
    };
    let tangential = rel - n * along;
    let t = tangential.length();
    let most = k.friction * dlambda * w;
    let keep = if t > most { most / t } else { 1.0 };
    let friction = tangential * (-(wi / w) * keep);
    Correction {
        position: (normal + friction) * scale,
        velocity: (normal * fresh + friction) * scale,
        lambda: dlambda * scale,
    }
}

/// The most partners one candidate keeps in an integration (found in the fixed search
/// order; a particle squeezed among more than this many others ignores the rest until the
/// next integration). Twelve equal spheres can touch one; 32 leaves room for overlaps.
pub const MAX_PARTNERS: usize = 32;

/// Below this many candidates a pass runs on one thread: rayon's hand-off costs more
/// than the work (the result is the same either way).
const PARALLEL_MIN: usize = 4096;

/// `f` of every slot in `slots`, in order: on the calling thread for a few, with rayon
/// for many.
fn map_slots<T: Send>(slots: &[u32], f: impl Fn(usize) -> T + Sync + Send) -> Vec<T> {
    if slots.len() < PARALLEL_MIN {
        slots.iter().map(|&a| f(a as usize)).collect()
    } else {
        slots.par_iter().map(|&a| f(a as usize)).collect()
    }
}

/// One partner of a candidate: its slot and the distance the two touch at.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
struct Partner {
    slot: u32,
    limit: f32,
}

/// The candidates as a step sees them: by their lattice indices, with where their data
/// lies in the arrays the step works on (the CPU engine steps a shape packed,
/// `step/layout.rs`) and whose pieces say which of them belong together.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Placed<'a> {
    pub candidates: &'a Candidates,
    /// Per candidate, its index in the state's arrays; None: its lattice index.
    pub at: Option<&'a [u32]>,
    /// Every particle's piece, by lattice index; None: the state's own.
    pub piece: Option<&'a [u32]>,
}

impl<'a> Placed<'a> {
    /// Candidates of a state stored in the lattice's order.
    pub fn in_lattice_order(candidates: &'a Candidates) -> Self {
        Placed {
            candidates,
            at: None,
            piece: None,
        }
    }
}

/// Scratch of the CPU contact solve, kept between integrations.
#[derive(Clone, Debug, Default)]
pub struct ContactSolver {
    cells: Vec<IVec3>,
    /// Per candidate: body, piece.
    body: Vec<u8>,
    piece: Vec<u32>,
    /// Bucket starts (table size + 1) and the candidates' slots in (bucket, slot) order.
    start: Vec<u32>,
    sorted: Vec<u32>,
    /// Per candidate: how many partners, and [`MAX_PARTNERS`] places for them.
    partners: Vec<u32>,
    partner: Vec<Partner>,
    /// Per candidate: its contacts now (those still overlapping).
    count: Vec<u32>,
    /// Per partner place: the pair's multiplier λ in this integration.
    lambda: Vec<f32>,
    /// The candidates' generation and the contact reach the lists were made for, and how
    /// far any particle may have moved since (a sum of each integration's largest move).
    built: Option<(u64, f32)>,
    drift: f32,
}

impl ContactSolver {
    /// Forget the partner lists (the state was replaced, or contacts were off while
    /// things moved): the next solve makes them afresh.
    pub fn forget(&mut self) {
        self.built = None;
    }

    /// Resolve the contacts among `candidates`: `pos`, `vel` are the positions and
    /// velocities after the integration (and the walls), `state` the ones before it, and
    /// no particle moved farther than `moved` in the integration. The partner lists are
    /// remade when the candidates change or the particles may have moved half the skin
    /// since they were made, then solved `iterations` times (module docs). Returns the
    /// particles it moved and the largest total move \[m\].
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn solve(
        &mut self,
        lattice: &Lattice,
        contacts: &Contacts,
        placed: Placed<'_>,
        state: &State,
        pos: &mut Vec3s,
        vel: &mut Vec3s,
        h: f32,
        room: Room,
        moved: f32,
    ) -> (Vec<u32>, f32) {
        let candidates = placed.candidates;
        // `cand` names the candidates in the lattice (its coordinates, pieces); `at` where
        // their positions, velocities and masses lie.
        let cand = candidates.list();
        let at = placed.at.unwrap_or(cand);
        let piece = placed.piece.unwrap_or(&state.piece);
        let n = cand.len();
        if n < 2 {
            return (Vec::new(), 0.0);
        }
        let k = ContactConstants::new(contacts, lattice, h);
        // Two particles each within s/2 of where they were when the lists were made are
        // still listed if they are within d now: the lists reach d + s.
        self.drift += moved;
        let current = Some((candidates.generation(), k.reach));
        if self.built != current
            || self.partners.len() != n
            || 2.0 * self.drift >= k.reach - k.distance
        {
            self.build(lattice, cand, at, piece, pos, k.inv_cell);
            self.find_partners(lattice, cand, at, pos, &k);
            self.built = current;
            self.drift = 0.0;
        }
        // Only candidates with a partner can move; most bodies most of the time have none.
        let active: Vec<u32> = (0..n as u32)
            .filter(|&a| self.partners[a as usize] > 0)
            .collect();
        if active.is_empty() {
            return (Vec::new(), 0.0);
        }
        let start: Vec<Vec3> = active
            .iter()
            .map(|&a| pos.get(at[a as usize] as usize))
            .collect();
        self.count.clear();
        self.count.resize(n, 0);
        // Each pair's λ starts the integration at 0; only active candidates read theirs.
        self.lambda.resize(n * MAX_PARTNERS, 0.0);
        for &a in &active {
            let a = a as usize;
            self.lambda[a * MAX_PARTNERS..a * MAX_PARTNERS + self.partners[a] as usize].fill(0.0);
        }
        let mut touched = vec![false; active.len()];
        for _ in 0..contacts.iterations.max(1) {
            if !self.iterate(at, &active, state, pos, vel, &k, room, &mut touched) {
                break;
            }
        }
        let mut pushed = Vec::new();
        let mut largest = 0.0f32;
        for (t, &a) in active.iter().enumerate() {
            if touched[t] {
                largest = largest.max(pos.get(at[a as usize] as usize).distance(start[t]));
                pushed.push(cand[a as usize]);
            }
        }
        self.drift += largest;
        (pushed, largest)
    }

    /// One Jacobi pass over the partners of the `active` candidates (those with any),
    /// whose data lies at `cand` in the arrays; false if nothing overlapped.
    #[allow(clippy::too_many_arguments)]
    fn iterate(
        &mut self,
        cand: &[u32],
        active: &[u32],
        state: &State,
        pos: &mut Vec3s,
        vel: &mut Vec3s,
        k: &ContactConstants,
        room: Room,
        touched: &mut [bool],
    ) -> bool {
        let this = &*self;
        let overlapping = |a: usize, p: &Partner| {
            let (i, j) = (cand[a] as usize, cand[p.slot as usize] as usize);
            pos.get(i).distance_squared(pos.get(j)) < p.limit * p.limit
        };
        let counts: Vec<u32> = map_slots(active, |a| {
            this.partners_of(a)
                .iter()
                .filter(|p| overlapping(a, p))
                .count() as u32
        });
        if counts.iter().all(|&c| c == 0) {
            return false;
        }
        for (&a, &c) in active.iter().zip(&counts) {
            self.count[a as usize] = c;
        }
        // A pinned particle does not give way.
        let inv_mass = |i: usize| {
            if state.is_held(i) {
                0.0
            } else {
                state.inv_mass()[i]
            }
        };
        let ContactSolver {
            partner,
            partners,
            count,
            lambda,
            ..
        } = self;
        let pos_now: &Vec3s = pos;
        // Each candidate's own corrections, and its own copy of each pair's λ (the pair's
        // other end computes the same numbers).
        let correct = |(a, lam): (usize, &mut [f32])| {
            let mut sum = Correction::default();
            if count[a] == 0 {
                return sum;
            }
            let i = cand[a] as usize;
            let (xi, xi0, wi) = (pos_now.get(i), state.pos.get(i), inv_mass(i));
            let mine = &partner[a * MAX_PARTNERS..a * MAX_PARTNERS + partners[a] as usize];
            for (p, l) in mine.iter().zip(lam.iter_mut()) {
                let s = p.slot as usize;
                let j = cand[s] as usize;
                let (xj, xj0) = (pos_now.get(j), state.pos.get(j));
                let dx = xi - xj;
                let dist2 = dx.length_squared();
                if dist2 >= p.limit * p.limit {
                    continue;
                }
                let dist = dist2.sqrt();
                if dist <= 1e-6 * p.limit {
                    continue;
                }
                let rel = (xi - xi0) - (xj - xj0);
                let before = xi0.distance(xj0);
                let scale = 1.0 / count[a].max(count[s]) as f32;
                let c = pair_correction(
                    k,
                    dx,
                    dist,
                    before,
                    p.limit,
                    rel,
                    wi,
                    inv_mass(j),
                    *l,
                    scale,
                );
                sum.position += c.position;
                sum.velocity += c.velocity;
                *l += c.lambda;
            }
            sum
        };
        let deltas: Vec<Correction> = if active.len() < PARALLEL_MIN {
            lambda
                .chunks_mut(MAX_PARTNERS)
                .enumerate()
                .map(correct)
                .collect()
        } else {
            lambda
                .par_chunks_mut(MAX_PARTNERS)
                .enumerate()
                .map(correct)
                .collect()
        };
        for (t, &a) in active.iter().enumerate() {
            let d = &deltas[a as usize];
            if d.position == Vec3::ZERO {
                continue;
            }
            let i = cand[a as usize] as usize;
            let wanted = pos.get(i) + d.position;
            let x = wanted.clamp(room.min, room.max);
            // What a wall took back of the push, it takes back of the kick too.
            pos.set(i, x);
            vel.set(i, vel.get(i) + (d.velocity + (x - wanted)) / k.h);
            touched[t] = true;
        }
        true
    }

    fn partners_of(&self, a: usize) -> &[Partner] {
        let m = self.partners[a] as usize;
        &self.partner[a * MAX_PARTNERS..a * MAX_PARTNERS + m]
    }

    /// The sorted spatial hash of the candidates at `pos` (module docs).
    /// (`cand`: the candidates' lattice indices, `at`: where their positions lie in `pos`,
    /// `piece`: every particle's piece by lattice index.)
    fn build(
        &mut self,
        lattice: &Lattice,
        cand: &[u32],
        at: &[u32],
        piece: &[u32],
        pos: &Vec3s,
        inv: f32,
    ) {
        let n = cand.len();
        let size = table_size(n);
        let mask = (size - 1) as u32;
        self.cells = if n < PARALLEL_MIN {
            at.iter()
                .map(|&i| cell_of(pos.get(i as usize), inv))
                .collect()
        } else {
            at.par_iter()
                .map(|&i| cell_of(pos.get(i as usize), inv))
                .collect()
        };
        self.body = cand
            .iter()
            .map(|&i| lattice.body_of_slab(lattice.coords(i as usize)[0]) as u8)
            .collect();
        self.piece = cand.iter().map(|&i| piece[i as usize]).collect();
        self.start.clear();
        self.start.resize(size + 1, 0);
        let buckets: Vec<u32> = self.cells.iter().map(|&c| cell_hash(c, mask)).collect();
        for &b in &buckets {
            self.start[b as usize + 1] += 1;
        }
        for b in 0..size {
            self.start[b + 1] += self.start[b];
        }
        let mut fill = self.start.clone();
        self.sorted.clear();
        self.sorted.resize(n, 0);
        for (a, &b) in buckets.iter().enumerate() {
            let at = &mut fill[b as usize];
            self.sorted[*at as usize] = a as u32;
            *at += 1;
        }
    }

    /// Every candidate's partners: the candidates closer than the distance they touch at,
    /// in the fixed order of the 27 cells around it and of their buckets.
    fn find_partners(
        &mut self,
        lattice: &Lattice,
        cand: &[u32],
        at: &[u32],
        pos: &Vec3s,
        k: &ContactConstants,
    ) {
        let n = cand.len();
        let mut partner = std::mem::take(&mut self.partner);
        partner.resize(n * MAX_PARTNERS, Partner::default());
        let this = &*self;
        let search =
            |(a, out): (usize, &mut [Partner])| this.search(lattice, cand, at, pos, k, a, out);
        let counts: Vec<u32> = if n < PARALLEL_MIN {
            partner
                .chunks_mut(MAX_PARTNERS)
                .enumerate()
                .map(search)
                .collect()
        } else {
            partner
                .par_chunks_mut(MAX_PARTNERS)
                .enumerate()
                .map(search)
                .collect()
        };
        self.partner = partner;
        self.partners = counts;
    }

    /// The partners of candidate `a` into `out`; returns how many.
    #[allow(clippy::too_many_arguments)]
    fn search(
        &self,
        lattice: &Lattice,
        cand: &[u32],
        at: &[u32],
        pos: &Vec3s,
        k: &ContactConstants,
        a: usize,
        out: &mut [Partner],
    ) -> u32 {
        let mask = (self.start.len() - 2) as u32;
        let i = cand[a] as usize;
        let xi = pos.get(at[a] as usize);
        let home = self.cells[a];
        let d2 = k.reach * k.reach;
        let ci = IVec3::from_array(lattice.coords(i).map(|v| v as i32));
        let mut found = 0;
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    let cell = home.wrapping_add(IVec3::new(dx, dy, dz));
                    let b = cell_hash(cell, mask) as usize;
                    for e in self.start[b]..self.start[b + 1] {
                        let s = self.sorted[e as usize] as usize;
                        if s == a || self.cells[s] != cell {
                            continue;
                        }
                        let j = cand[s] as usize;
                        if xi.distance_squared(pos.get(at[s] as usize)) >= d2 {
                            continue;
                        }
                        let mut limit = k.distance;
                        if self.body[s] == self.body[a] && self.piece[s] == self.piece[a] {
                            let cj = IVec3::from_array(lattice.coords(j).map(|v| v as i32));
                            let off = cj - ci;
                            if rest_neighbours(off) {
                                continue;
                            }
                            let p = lattice.bodies()[usize::from(self.body[a])].spacing;
                            limit = limit.min(p * off.as_vec3().length());
                        }
                        if found < MAX_PARTNERS {
                            out[found] = Partner {
                                slot: s as u32,
                                limit,
                            };
                            found += 1;
                        }
                    }
                }
            }
        }
        found as u32
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_spring_offsets_are_the_rest_neighbours() {
        let mut found = 0;
        for x in -3..=3 {
            for y in -3..=3 {
                for z in -3..=3 {
                    let d = IVec3::new(x, y, z);
                    let spring = crate::lattice::OFFSETS
                        .iter()
                        .any(|o| IVec3::from_array(*o) == d);
                    assert_eq!(rest_neighbours(d), spring, "{d}");
                    found += usize::from(spring);
                }
            }
        }
        assert_eq!(found, crate::lattice::BITS);
    }

    #[test]
    fn a_pair_gets_equal_and_opposite_corrections() {
        let k = ContactConstants {
            distance: 0.1,
            reach: 0.15,
            inv_cell: 1.0 / 0.15,
            alpha_tilde: 0.0,
            gamma: 0.0,
            friction: 0.3,
            h: 1e-3,
        };
        let dx = Vec3::new(0.03, 0.05, -0.02);
        let rel = Vec3::new(-0.01, 0.002, 0.004);
        let before = 0.1;
        let a = pair_correction(&k, dx, dx.length(), before, 0.1, rel, 1.0, 1.0, 0.0, 1.0);
        let b = pair_correction(&k, -dx, dx.length(), before, 0.1, -rel, 1.0, 1.0, 0.0, 1.0);
        for (a, b) in [(a.position, b.position), (a.velocity, b.velocity)] {
            assert!((a + b).length() < 1e-7, "{a} {b}");
        }
        // The normal part closes the gap: both together move the pair d − dist apart.
        let n = dx.normalize();
        assert!(((a.position - b.position).dot(n) - (0.1 - dx.length())).abs() < 1e-6);
        // An overlap that was there before the integration is pushed out with no kick.
        let old = pair_correction(
            &k,
            dx,
            dx.length(),
            dx.length(),
            0.1,
            rel,
            1.0,
            1.0,
            0.0,
            1.0,
        );
        assert_eq!(old.position, a.position);
        // A fresh overlap kicks by all of its push.
        assert_eq!(a.velocity, a.position);
        assert!(old.velocity.dot(n).abs() < 1e-6, "{}", old.velocity);
    }
}
