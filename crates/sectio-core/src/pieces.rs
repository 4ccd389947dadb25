//! Pieces: the connected components of the lattice over alive springs, with stable ids
//! and per-piece metrics.
//!
//! # Method
//!
//! Union-find over the 12 even bits of each particle (every spring once), on runs of
//! particles joined along z, linking the larger root under the smaller, with path halving; the root of a component is its lowest
//! particle index. Cuts only remove springs, so a piece can only split: each new component
//! lies inside one old piece. The largest component of an old piece keeps its id (ties: the
//! lower root), the others get fresh ids in order of their lowest particle. That recount
//! takes tens of milliseconds at 1M particles, too slow to follow every blade move, so
//! after a blade move the tracker instead searches from the ends of each broken spring
//! ([`PieceTracker::after_cut`]): microseconds while the blade is inside the body, a
//! search or a recount only on the step where a piece comes off.
//!
//! Metrics compare a piece with its own rest shape (the grid): centroid shift, rotation of
//! the best rigid alignment and the RMS distance left after it (Horn's closed form with
//! quaternions, solved by Jacobi sweeps on a 4×4 symmetric matrix in f64), the distances
//! divided by the diagonal of the piece's rest bounding box. Sums are taken per fixed block
//! of rows and added in order, so the metrics too are the same for any thread count.
//!
//! A shape's parts that lie closer than the lattice resolves share particles and start as
//! one piece; [`joined_parts`] finds them (the inside particles' own components against
//! the pieces), so that the command line and the viewer can say so rather than let one
//! part hang from another unannounced.

use std::collections::HashMap;

use glam::{DMat3, DVec3};
use rayon::prelude::*;
use serde::Serialize;

use crate::lattice::{BITS, Lattice, SpringKind, kind_of_bit};
use crate::state::State;

/// The first bend bit: bend bit `b` runs the way of structural bit `b - BEND_FIRST`.
const BEND_FIRST: usize = 18;

/// Component roots (lowest particle index of each component) for every particle.
///
/// Particles joined along z by their structural spring form runs; a run is represented
/// by its first particle (its *head*), so union-find works on heads, and consecutive
/// particles of a run whose neighbours through a bit lie in the same neighbouring run
/// repeat the same union, which is skipped. On an uncut 100³ lattice this turns 12 M
/// unions into about 0.1 M.
pub fn component_roots(lattice: &Lattice, alive: &[u32]) -> Vec<u32> {
    const MINUS_Z: u32 = 1 << 5;
    const PLUS_Z: u32 = 1 << 4;
    const EVEN_BITS: u32 = 0x0055_5555;
    let n = lattice.len();
    let nz = lattice.row_len();
    let offsets: [isize; BITS] = std::array::from_fn(|b| lattice.index_offset(b));
    let mut head: Vec<u32> = Vec::with_capacity(n);
    for i in 0..n {
        let h = if i % nz != 0 && alive[i] & MINUS_Z != 0 {
            head[i - 1]
        } else {
            i as u32
        };
        head.push(h);
    }
    let mut parent: Vec<u32> = (0..n as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            let gp = parent[parent[x as usize] as usize];
            parent[x as usize] = gp;
            x = gp;
        }
        x
    }
    for row in 0..lattice.rows() {
        let mut last = [(u32::MAX, u32::MAX); BITS];
        for i in row * nz..(row + 1) * nz {
            let mut bits = alive[i] & EVEN_BITS & !PLUS_Z;
            while bits != 0 {
                let b = bits.trailing_zeros() as usize;
                bits &= bits - 1;
                let j = (i as isize + offsets[b]) as usize;
                let pair = (head[i], head[j]);
                if last[b] == pair {
                    continue;
                }
                last[b] = pair;
                let (ri, rj) = (find(&mut parent, pair.0), find(&mut parent, pair.1));
                if ri != rj {
                    let (lo, hi) = if ri < rj { (ri, rj) } else { (rj, ri) };
                    parent[hi as usize] = lo;
                }
            }
        }
    }
    for i in 0..n {
        let r = find(&mut parent, head[i]);
        parent[i] = r;
    }
    parent
}

/// The least number of particles inside a shape's mesh that counts as a part of it in
/// [`joined_parts`]: a cell's corners. Fewer are a sharp tip or a thin rim the lattice
/// meets in a few places, not a part of its own.
pub const LEAST_PART: usize = 8;

/// A shape whose parts the lattice joins through particles outside its mesh.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct JoinedParts {
    /// The body (object) number.
    pub body: usize,
    /// Groups of at least [`LEAST_PART`] particles inside the mesh that springs between
    /// inside particles alone keep apart.
    pub parts: usize,
    /// The pieces the body is, with the springs of the particles outside the mesh too.
    pub pieces: usize,
}

/// The shapes whose parts are joined into fewer pieces than they have (`alive`: the rest
/// masks). A particle exists where its cells hold some of the mesh, so two parts of a
/// mesh less than about two spacings apart share the particles between them, and so do
/// the two sides of a neck thinner than a spacing; the lattice resolves neither. Found by
/// comparing the components of the inside particles alone (over springs with both ends
/// inside) with those of every particle: none in a part on its own, a ring, a hollow
/// ball, a mesh of several parts that are far enough apart.
pub fn joined_parts(lattice: &Lattice, alive: &[u32]) -> Vec<JoinedParts> {
    let shaped: Vec<usize> = (0..lattice.bodies().len())
        .filter(|&k| lattice.bodies()[k].shape.is_some())
        .collect();
    if shaped.is_empty() {
        return Vec::new();
    }
    let n = lattice.len();
    let inside: Vec<bool> = (0..n).map(|i| lattice.is_inside(i)).collect();
    let inside_masks: Vec<u32> = (0..n)
        .map(|i| {
            if !inside[i] {
                return 0;
            }
            // A bend spring spans two cells: it jumps a gap unless its middle, the
            // structural neighbour the same way, is inside too.
            (0..BITS).fold(alive[i], |m, b| {
                let middle = || {
                    kind_of_bit(b) != SpringKind::Bend
                        || lattice
                            .neighbour(i, b - BEND_FIRST)
                            .is_some_and(|h| inside[h])
                };
                match lattice.neighbour(i, b) {
                    Some(j) if inside[j] && middle() => m,
                    _ => m & !(1 << b),
                }
            })
        })
        .collect();
    let inside_roots = component_roots(lattice, &inside_masks);
    let all_roots = component_roots(lattice, alive);
    let mut out = Vec::new();
    for k in shaped {
        let mut sizes: HashMap<u32, usize> = HashMap::new();
        let mut pieces = std::collections::HashSet::new();
        for i in lattice.body_particles(k) {
            pieces.insert(all_roots[i]);
            if inside[i] {
                *sizes.entry(inside_roots[i]).or_default() += 1;
            }
        }
        let parts = sizes.values().filter(|&&s| s >= LEAST_PART).count();
        if parts > pieces.len() {
            out.push(JoinedParts {
                body: k,
                parts,
                pieces: pieces.len(),
            });
        }
    }
    out
}

/// The piece id of an absent particle ([`crate::state::flags::ABSENT`]): it belongs to
/// no piece.
pub const NO_PIECE: u32 = u32::MAX;

/// One piece's id and size.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
pub struct Piece {
    pub id: u32,
    pub particles: u64,
}

/// Keeps `State::piece` up to date with stable ids.
#[derive(Clone, Debug, Default)]
pub struct PieceTracker {
    next_id: u32,
    pieces: Vec<Piece>,
    search: Search,
}

/// Scratch of the two-sided searches: a visit stamp per particle and two queues.
#[derive(Clone, Debug, Default)]
struct Search {
    mark: Vec<u32>,
    stamp: u32,
    from_a: Vec<u32>,
    from_b: Vec<u32>,
}

/// How a two-sided search ended.
enum Verdict {
    /// The two ends are still connected.
    Joined,
    /// The side in this queue was explored completely: it is a piece of its own.
    Apart(Side),
    /// The search used up its budget.
    GaveUp,
}

enum Side {
    A,
    B,
}

impl Search {
    /// Breadth-first searches from `a` and from `b` over alive springs, one particle of
    /// each in turn, until they meet or one of them runs out of particles. Expands at most
    /// `budget` particles; `budget` is decreased by what was used.
    fn run(
        &mut self,
        lattice: &Lattice,
        alive: &[u32],
        a: u32,
        b: u32,
        budget: &mut usize,
    ) -> Verdict {
        if self.mark.len() != alive.len() || self.stamp > u32::MAX - 2 {
            self.mark = vec![0; alive.len()];
            self.stamp = 0;
        }
        self.stamp += 2;
        let (sa, sb) = (self.stamp - 1, self.stamp);
        self.from_a.clear();
        self.from_b.clear();
        self.from_a.push(a);
        self.from_b.push(b);
        self.mark[a as usize] = sa;
        self.mark[b as usize] = sb;
        let (mut ha, mut hb) = (0usize, 0usize);
        loop {
            if ha == self.from_a.len() {
                return Verdict::Apart(Side::A);
            }
            if hb == self.from_b.len() {
                return Verdict::Apart(Side::B);
            }
            if *budget < 2 {
                return Verdict::GaveUp;
            }
            *budget -= 2;
            let (u, v) = (self.from_a[ha], self.from_b[hb]);
            ha += 1;
            hb += 1;
            if expand(lattice, alive, u, sa, sb, &mut self.mark, &mut self.from_a)
                || expand(lattice, alive, v, sb, sa, &mut self.mark, &mut self.from_b)
            {
                return Verdict::Joined;
            }
        }
    }
}

/// Visit the alive neighbours of `u` for the search stamped `own`; true if one of them
/// was already reached by the search stamped `other`.
fn expand(
    lattice: &Lattice,
    alive: &[u32],
    u: u32,
    own: u32,
    other: u32,
    mark: &mut [u32],
    queue: &mut Vec<u32>,
) -> bool {
    let mut bits = alive[u as usize];
    while bits != 0 {
        let b = bits.trailing_zeros() as usize;
        bits &= bits - 1;
        let v = (u as isize + lattice.index_offset(b)) as usize;
        if mark[v] == other {
            return true;
        }
        if mark[v] != own {
            mark[v] = own;
            queue.push(v as u32);
        }
    }
    false
}

impl PieceTracker {
    /// Label the state's pieces from scratch (ids 0, 1, … in order of lowest particle).
    pub fn new(lattice: &Lattice, state: &mut State) -> Self {
        let roots = component_roots(lattice, &state.alive);
        let mut ids: HashMap<u32, u32> = HashMap::new();
        let mut pieces: Vec<Piece> = Vec::new();
        for (i, &r) in roots.iter().enumerate() {
            if state.is_absent(i) {
                state.piece[i] = NO_PIECE;
                continue;
            }
            let next = ids.len() as u32;
            let id = *ids.entry(r).or_insert(next);
            if id as usize == pieces.len() {
                pieces.push(Piece { id, particles: 0 });
            }
            pieces[id as usize].particles += 1;
            state.piece[i] = id;
        }
        PieceTracker {
            next_id: pieces.len() as u32,
            pieces,
            search: Search::default(),
        }
    }

    /// The pieces, largest first (ties: lower id).
    pub fn pieces(&self) -> Vec<Piece> {
        let mut p = self.pieces.clone();
        p.sort_by(|a, b| b.particles.cmp(&a.particles).then(a.id.cmp(&b.id)));
        p
    }

    pub fn count(&self) -> usize {
        self.pieces.len()
    }

    /// Follow the springs one blade move broke (each as (lower, higher) particle); returns
    /// true if a piece split.
    ///
    /// For each broken spring whose ends are still in one piece, two searches start from
    /// its ends: while the blade is inside the body they meet a few springs away, around
    /// the edge; when a piece comes off, the search on its side runs out first, having
    /// visited exactly the new piece (never the larger side), which takes a fresh id. A
    /// step whose searches would visit more than an eighth of the lattice falls back to
    /// [`PieceTracker::update`], so the cost is bounded by a recount.
    pub fn after_cut(
        &mut self,
        lattice: &Lattice,
        state: &mut State,
        broken: &[(u32, u32)],
    ) -> bool {
        self.follow(lattice, state, broken, (lattice.len() / 8).max(4096))
    }

    fn follow(
        &mut self,
        lattice: &Lattice,
        state: &mut State,
        broken: &[(u32, u32)],
        mut budget: usize,
    ) -> bool {
        let mut split = false;
        for &(a, b) in broken {
            if state.piece[a as usize] != state.piece[b as usize] {
                continue;
            }
            match self.search.run(lattice, &state.alive, a, b, &mut budget) {
                Verdict::Joined => {}
                Verdict::GaveUp => return self.update(lattice, state) || split,
                Verdict::Apart(side) => {
                    let part = match side {
                        Side::A => &self.search.from_a,
                        Side::B => &self.search.from_b,
                    };
                    let old = state.piece[part[0] as usize];
                    let id = self.next_id;
                    self.next_id += 1;
                    for &p in part {
                        state.piece[p as usize] = id;
                    }
                    if let Some(o) = self.pieces.iter_mut().find(|p| p.id == old) {
                        o.particles -= part.len() as u64;
                    }
                    self.pieces.push(Piece {
                        id,
                        particles: part.len() as u64,
                    });
                    split = true;
                }
            }
        }
        split
    }

    /// Recompute from scratch (after springs were cut); returns true if a piece split.
    pub fn update(&mut self, lattice: &Lattice, state: &mut State) -> bool {
        let roots = component_roots(lattice, &state.alive);
        // Components by root, with their size and the old piece they came from.
        let mut comps: HashMap<u32, (u64, u32)> = HashMap::new();
        for (i, &r) in roots.iter().enumerate() {
            if state.is_absent(i) {
                continue;
            }
            let e = comps.entry(r).or_insert((0, state.piece[i]));
            e.0 += 1;
        }
        if comps.len() == self.pieces.len() {
            return false;
        }
        let mut by_old: HashMap<u32, Vec<(u32, u64)>> = HashMap::new();
        for (&root, &(size, old)) in &comps {
            by_old.entry(old).or_default().push((root, size));
        }
        let mut new_id: HashMap<u32, u32> = HashMap::new();
        let mut fresh: Vec<u32> = Vec::new();
        for (old, mut list) in by_old {
            list.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
            new_id.insert(list[0].0, old);
            fresh.extend(list[1..].iter().map(|c| c.0));
        }
        fresh.sort_unstable();
        for root in fresh {
            new_id.insert(root, self.next_id);
            self.next_id += 1;
        }
        for (i, &r) in roots.iter().enumerate() {
            state.piece[i] = if state.is_absent(i) {
                NO_PIECE
            } else {
                new_id[&r]
            };
        }
        self.pieces = comps
            .iter()
            .map(|(r, c)| Piece {
                id: new_id[r],
                particles: c.0,
            })
            .collect();
        self.pieces.sort_by_key(|p| p.id);
        true
    }
}

/// How a piece moved and deformed relative to its rest shape.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct PieceMetrics {
    pub id: u32,
    pub particles: u64,
    /// |centroid − rest centroid| / rest bounding-box diagonal.
    pub centroid_shift: f64,
    /// |centroid − rest centroid| \[m\].
    pub centroid_shift_m: f64,
    /// Angle of the best rigid rotation from the rest shape \[degrees\].
    pub rotation_deg: f64,
    /// RMS distance after the best rigid alignment / rest bounding-box diagonal.
    pub shape_error: f64,
}

#[derive(Clone, Copy, Debug)]
struct Sums {
    n: f64,
    x: DVec3,
    r: DVec3,
    xx: f64,
    rr: f64,
    rx: DMat3,
    rmin: DVec3,
    rmax: DVec3,
}

impl Default for Sums {
    fn default() -> Self {
        Sums {
            n: 0.0,
            x: DVec3::ZERO,
            r: DVec3::ZERO,
            xx: 0.0,
            rr: 0.0,
            rx: DMat3::ZERO,
            rmin: DVec3::splat(f64::INFINITY),
            rmax: DVec3::splat(f64::NEG_INFINITY),
        }
    }
}

impl Sums {
    fn add(&mut self, x: DVec3, r: DVec3) {
        self.n += 1.0;
        self.x += x;
        self.r += r;
        self.xx += x.length_squared();
        self.rr += r.length_squared();
        // rx = Σ r xᵀ, column j is r * x_j.
        self.rx += DMat3::from_cols(r * x.x, r * x.y, r * x.z);
        self.rmin = self.rmin.min(r);
        self.rmax = self.rmax.max(r);
    }

    fn merge(&mut self, o: &Sums) {
        self.n += o.n;
        self.x += o.x;
        self.r += o.r;
        self.xx += o.xx;
        self.rr += o.rr;
        self.rx += o.rx;
        self.rmin = self.rmin.min(o.rmin);
        self.rmax = self.rmax.max(o.rmax);
    }

    /// `step` is the spacing p: a piece of one particle (or one row) has a degenerate
    /// bounding box, so the size is never taken below one cell.
    fn metrics(&self, id: u32, step: f64) -> PieceMetrics {
        let n = self.n;
        let (cx, cr) = (self.x / n, self.r / n);
        let diag = (self.rmax - self.rmin).length().max(step);
        // Centred sums.
        let s = self.rx - DMat3::from_cols(cr * cx.x, cr * cx.y, cr * cx.z) * n;
        let xx = self.xx - n * cx.length_squared();
        let rr = self.rr - n * cr.length_squared();
        let (lambda, q) = horn(&s);
        let rms = ((xx + rr - 2.0 * lambda).max(0.0) / n).sqrt();
        // A single particle has no orientation.
        let angle = if n < 2.0 {
            0.0
        } else {
            2.0 * q[0].abs().min(1.0).acos()
        };
        PieceMetrics {
            id,
            particles: n as u64,
            centroid_shift: (cx - cr).length() / diag,
            centroid_shift_m: (cx - cr).length(),
            rotation_deg: angle.to_degrees(),
            shape_error: rms / diag,
        }
    }
}

/// Best rotation taking centred rest points onto centred current points, from
/// S = Σ r xᵀ: the largest eigenvalue of Horn's 4×4 matrix and its unit quaternion (w first).
fn horn(s: &DMat3) -> (f64, [f64; 4]) {
    let e = |r: usize, c: usize| s.col(c)[r];
    let (sxx, sxy, sxz) = (e(0, 0), e(0, 1), e(0, 2));
    let (syx, syy, syz) = (e(1, 0), e(1, 1), e(1, 2));
    let (szx, szy, szz) = (e(2, 0), e(2, 1), e(2, 2));
    let mut m = [
        [sxx + syy + szz, syz - szy, szx - sxz, sxy - syx],
        [syz - szy, sxx - syy - szz, sxy + syx, szx + sxz],
        [szx - sxz, sxy + syx, -sxx + syy - szz, syz + szy],
        [sxy - syx, szx + sxz, syz + szy, -sxx - syy + szz],
    ];
    let (values, vectors) = jacobi_eigen4(&mut m);
    let best = (0..4)
        .max_by(|&a, &b| values[a].total_cmp(&values[b]))
        .unwrap_or(0);
    let column = |k: usize| [0, 1, 2, 3].map(|r| vectors[r][k]);
    // Points on one line fit every turn about that line equally well (the largest
    // eigenvalue is double): of those, the least rotation, the unit quaternion of the
    // tied eigenvectors' span nearest the identity (its largest w), so that a straight rod
    // at rest reports 0°, not a half turn about itself.
    let scale = values.iter().fold(0.0f64, |a, v| a.max(v.abs()));
    let tied: Vec<usize> = (0..4)
        .filter(|&k| values[best] - values[k] <= 1e-9 * scale)
        .collect();
    let mut q = [0.0; 4];
    for &k in &tied {
        let v = column(k);
        for r in 0..4 {
            q[r] += v[0] * v[r];
        }
    }
    let norm = q.iter().map(|x| x * x).sum::<f64>().sqrt();
    if tied.len() < 2 || norm < 1e-6 {
        return (values[best], column(best));
    }
    (values[best], q.map(|x| x / norm))
}

/// Eigen-decomposition of a symmetric 4×4 matrix by cyclic Jacobi rotations.
/// Returns the eigenvalues and the eigenvectors as columns.
fn jacobi_eigen4(a: &mut [[f64; 4]; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut v = [[0.0; 4]; 4];
    for (i, row) in v.iter_mut().enumerate() {
        row[i] = 1.0;
    }
    for _sweep in 0..50 {
        let off: f64 = (0..4)
            .flat_map(|p| (p + 1..4).map(move |q| (p, q)))
            .map(|(p, q)| a[p][q] * a[p][q])
            .sum();
        let scale: f64 = (0..4).map(|i| a[i][i] * a[i][i]).sum::<f64>() + off;
        if off <= 1e-30 * scale.max(1e-300) {
            break;
        }
        for p in 0..4 {
            for q in p + 1..4 {
                if a[p][q] == 0.0 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                for k in 0..4 {
                    let (akp, akq) = (a[k][p], a[k][q]);
                    a[k][p] = c * akp - s * akq;
                    a[k][q] = s * akp + c * akq;
                }
                for k in 0..4 {
                    let (apk, aqk) = (a[p][k], a[q][k]);
                    a[p][k] = c * apk - s * aqk;
                    a[q][k] = s * apk + c * aqk;
                }
                for row in v.iter_mut() {
                    let (vkp, vkq) = (row[p], row[q]);
                    row[p] = c * vkp - s * vkq;
                    row[q] = s * vkp + c * vkq;
                }
            }
        }
    }
    ([a[0][0], a[1][1], a[2][2], a[3][3]], v)
}

/// Metrics of every piece, largest first (ties: lower id).
pub fn piece_metrics(lattice: &Lattice, state: &State) -> Vec<PieceMetrics> {
    const BLOCK: usize = 4096;
    let origin = lattice.origin.as_dvec3();
    let blocks: Vec<HashMap<u32, Sums>> = (0..state.len().div_ceil(BLOCK))
        .into_par_iter()
        .map(|blk| {
            let mut sums: HashMap<u32, Sums> = HashMap::new();
            for i in blk * BLOCK..((blk + 1) * BLOCK).min(state.len()) {
                if state.piece[i] == NO_PIECE {
                    continue;
                }
                let x = state.pos.get(i).as_dvec3() - origin;
                let r = lattice.rest_position(i).as_dvec3() - origin;
                sums.entry(state.piece[i]).or_default().add(x, r);
            }
            sums
        })
        .collect();
    let mut total: HashMap<u32, Sums> = HashMap::new();
    for blk in &blocks {
        let mut ids: Vec<&u32> = blk.keys().collect();
        ids.sort_unstable();
        for id in ids {
            total.entry(*id).or_default().merge(&blk[id]);
        }
    }
    let mut out: Vec<PieceMetrics> = total
        .iter()
        .map(|(id, s)| s.metrics(*id, f64::from(lattice.spacing)))
        .collect();
    out.sort_by(|a, b| b.particles.cmp(&a.particles).then(a.id.cmp(&b.id)));
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{Quat, Vec3};

    #[test]
    fn rigid_motion_has_no_shape_error() {
        let lattice = Lattice::new([5, 4, 3], 0.1, Vec3::new(1.0, 0.0, 2.0));
        let mut state = State::at_rest(&lattice, 1.0);
        let rot = Quat::from_axis_angle(Vec3::new(1.0, 2.0, 0.5).normalize(), 0.7);
        let shift = Vec3::new(0.3, -0.2, 0.1);
        for i in 0..lattice.len() {
            let r = lattice.rest_position(i);
            state.pos.set(i, rot * (r - Vec3::ONE) + Vec3::ONE + shift);
        }
        let _ = PieceTracker::new(&lattice, &mut state);
        let m = piece_metrics(&lattice, &state);
        assert_eq!(m.len(), 1);
        assert!(m[0].shape_error < 1e-6, "{m:?}");
        assert!(
            (m[0].rotation_deg - 0.7f64.to_degrees()).abs() < 1e-3,
            "{m:?}"
        );
        // The centroid moved by the shift plus the rotation of the centroid about (1,1,1).
        let rest_c = Vec3::new(1.2, 0.15, 2.1);
        let moved = rot * (rest_c - Vec3::ONE) + Vec3::ONE + shift;
        let diag = Vec3::new(0.4, 0.3, 0.2).length();
        assert!((m[0].centroid_shift - f64::from((moved - rest_c).length() / diag)).abs() < 1e-5);
    }

    #[test]
    fn a_stretch_is_a_shape_error() {
        let lattice = Lattice::new([4, 4, 4], 0.1, Vec3::ZERO);
        let mut state = State::at_rest(&lattice, 1.0);
        for i in 0..lattice.len() {
            let r = lattice.rest_position(i);
            state.pos.set(i, Vec3::new(r.x * 1.5, r.y, r.z));
        }
        let _ = PieceTracker::new(&lattice, &mut state);
        let m = piece_metrics(&lattice, &state);
        assert!(m[0].shape_error > 0.05, "{m:?}");
        assert!(m[0].rotation_deg < 1e-3);
    }

    #[test]
    fn a_rod_turns_only_as_far_as_it_is_turned() {
        // Points on a line fit any turn about it: the metric takes the least of them.
        for dims in [[6, 1, 1], [1, 5, 1], [1, 1, 4]] {
            let lattice = Lattice::new(dims, 0.1, Vec3::new(0.2, 0.3, -0.1));
            let mut state = State::at_rest(&lattice, 1.0);
            let _ = PieceTracker::new(&lattice, &mut state);
            let m = piece_metrics(&lattice, &state);
            assert!(m[0].rotation_deg < 1e-3, "{dims:?} at rest: {m:?}");
            // Half a radian about an axis across the rod.
            let across = if dims[0] > 1 { Vec3::Z } else { Vec3::X };
            let rot = Quat::from_axis_angle(across, 0.5);
            for i in 0..lattice.len() {
                state.pos.set(i, rot * lattice.rest_position(i));
            }
            let m = piece_metrics(&lattice, &state);
            assert!(
                (m[0].rotation_deg - 0.5f64.to_degrees()).abs() < 1e-3,
                "{dims:?} turned: {m:?}"
            );
        }
    }

    #[test]
    fn splitting_keeps_the_larger_part_s_id() {
        let lattice = Lattice::new([6, 2, 2], 0.1, Vec3::ZERO);
        let mut state = State::at_rest(&lattice, 1.0);
        let mut tracker = PieceTracker::new(&lattice, &mut state);
        assert_eq!(tracker.count(), 1);
        // Cut every spring crossing between ix = 1 and ix = 2 (structural, shear and bend).
        for i in 0..lattice.len() {
            for b in 0..BITS {
                if let Some(j) = lattice.neighbour(i, b) {
                    let (a, c) = (lattice.coords(i)[0], lattice.coords(j)[0]);
                    if a.min(c) <= 1 && a.max(c) >= 2 {
                        state.alive[i] &= !(1 << b);
                    }
                }
            }
        }
        assert!(tracker.update(&lattice, &mut state));
        let pieces = tracker.pieces();
        assert_eq!(
            pieces,
            vec![
                Piece {
                    id: 0,
                    particles: 16
                },
                Piece {
                    id: 1,
                    particles: 8
                }
            ]
        );
        assert_eq!(state.piece[0], 1, "the small end got the fresh id");
        assert_eq!(state.piece[lattice.len() - 1], 0);
        assert!(
            !tracker.update(&lattice, &mut state),
            "nothing more to split"
        );
    }
}

#[cfg(test)]
mod component_tests {
    use super::*;
    use crate::bench::SplitMix64;
    use glam::Vec3;

    /// Labels by relaxation over every spring: slow and obviously right.
    fn reference(lattice: &Lattice, alive: &[u32]) -> Vec<u32> {
        let n = lattice.len();
        let mut label: Vec<u32> = (0..n as u32).collect();
        // Relax to the minimum label until nothing changes.
        loop {
            let mut changed = false;
            for i in 0..n {
                for b in 0..BITS {
                    if alive[i] & (1 << b) != 0 {
                        let j = (i as isize + lattice.index_offset(b)) as usize;
                        let m = label[i].min(label[j]);
                        if label[i] != m || label[j] != m {
                            label[i] = m;
                            label[j] = m;
                            changed = true;
                        }
                    }
                }
            }
            if !changed {
                return label;
            }
        }
    }

    #[test]
    fn runs_give_the_same_components_as_plain_relaxation() {
        let lattice = Lattice::new([5, 4, 7], 0.1, Vec3::ZERO);
        for seed in 0..50 {
            let mut state = State::at_rest(&lattice, 1.0);
            let mut rng = SplitMix64(seed);
            let cuts = (rng.next_u64() % 900) as usize;
            for _ in 0..cuts {
                let i = (rng.next_u64() % lattice.len() as u64) as usize;
                let b = (rng.next_u64() % BITS as u64) as usize;
                if let Some(j) = lattice.neighbour(i, b) {
                    state.alive[i] &= !(1 << b);
                    state.alive[j] &= !(1 << (b ^ 1));
                }
            }
            assert_eq!(
                component_roots(&lattice, &state.alive),
                reference(&lattice, &state.alive),
                "seed {seed}"
            );
        }
    }
}

#[cfg(test)]
mod incremental_tests {
    use super::*;
    use crate::bench::SplitMix64;
    use glam::Vec3;

    /// The same partition, whatever the ids.
    fn same_partition(a: &[u32], b: &[u32]) -> bool {
        let mut ab: HashMap<u32, u32> = HashMap::new();
        let mut ba: HashMap<u32, u32> = HashMap::new();
        a.iter()
            .zip(b)
            .all(|(&x, &y)| *ab.entry(x).or_insert(y) == y && *ba.entry(y).or_insert(x) == x)
    }

    #[test]
    fn following_cuts_gives_the_same_pieces_as_a_recount() {
        let lattice = Lattice::new([6, 5, 7], 0.1, Vec3::ZERO);
        for seed in 0..40 {
            let mut state = State::at_rest(&lattice, 1.0);
            let mut tracker = PieceTracker::new(&lattice, &mut state);
            let mut rng = SplitMix64(seed);
            // Cut in batches, like blade moves, then compare with a fresh labelling.
            for _ in 0..30 {
                let mut broken = Vec::new();
                for _ in 0..(rng.next_u64() % 60) {
                    let i = (rng.next_u64() % lattice.len() as u64) as usize;
                    let b = (rng.next_u64() % BITS as u64) as usize;
                    if let Some(j) = lattice.neighbour(i, b)
                        && state.alive[i] & (1 << b) != 0
                    {
                        state.alive[i] &= !(1 << b);
                        state.alive[j] &= !(1 << (b ^ 1));
                        broken.push((i.min(j) as u32, i.max(j) as u32));
                    }
                }
                // Small budgets exercise the fall-back to a recount.
                let budget = if seed % 2 == 0 {
                    1 << 20
                } else {
                    8 + (rng.next_u64() % 200) as usize
                };
                tracker.follow(&lattice, &mut state, &broken, budget);
                let mut fresh = state.clone();
                let recount = PieceTracker::new(&lattice, &mut fresh);
                assert!(same_partition(&state.piece, &fresh.piece), "seed {seed}");
                assert_eq!(tracker.count(), recount.count(), "seed {seed}");
                let mut sizes: Vec<u64> = tracker.pieces().iter().map(|p| p.particles).collect();
                let mut expected: Vec<u64> = recount.pieces().iter().map(|p| p.particles).collect();
                sizes.sort_unstable();
                expected.sort_unstable();
                assert_eq!(sizes, expected, "seed {seed}");
            }
        }
    }
}
